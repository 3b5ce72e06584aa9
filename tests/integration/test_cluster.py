"""`--cluster`: the Monte Carlo commands on a real Dask scheduler and workers (loopback subprocesses of .venv/bin).

Each cluster is a `dask scheduler` and two `dask worker` processes (no nanny, one thread, no dashboard, bound to
127.0.0.1) started by the test and always stopped (workers killed, scheduler terminated). The commands run on the
cluster as `tandem` subprocesses and locally in this process; the one Dask client here (the lost-worker test's
watcher) is closed before anything else runs, so no Dask thread is alive when the local pool forks.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from tandem.cli.main import main
from tandem.compute import work_pool
from tandem.config.shipped import SHIPPED_DIR

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
DASK = str(BIN / "dask")
TANDEM = str(BIN / "tandem")

# One xdist worker runs this module (`make test` uses --dist loadgroup): one shared cluster, not one per worker.
pytestmark = pytest.mark.xdist_group("cluster")

VERIFY = ["verify", "x+", "theta+", "--samples", "16", "--seed", "3"]
TRIALS = 6
ROLLOUT = ["rollout", "x+", "--trials", str(TRIALS), "--distance", "0.3", "--seed", "5"]


@dataclass
class Cluster:
    """A loopback Dask scheduler and its worker processes."""

    address: str
    scheduler: subprocess.Popen[bytes]
    workers: list[subprocess.Popen[bytes]] = field(default_factory=list)


def _stop(procs: list[subprocess.Popen[bytes]]) -> None:
    """Kill the workers (nothing of theirs is kept), then stop the scheduler."""
    for p in reversed(procs):
        if p.poll() is None:
            p.kill() if p is not procs[0] else p.terminate()
    for p in procs:
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=5)


def _start_cluster(tmp: Path, n_workers: int) -> Iterator[Cluster]:
    file = tmp / "scheduler.json"
    procs: list[subprocess.Popen[bytes]] = []
    log = (tmp / "dask.log").open("wb")
    try:
        sched = subprocess.Popen(
            [DASK, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file", str(file)],
            stdout=log,
            stderr=subprocess.STDOUT,
            cwd=tmp,
        )
        procs.append(sched)
        deadline = time.monotonic() + 20
        while not file.exists() or not file.read_text().strip().endswith("}"):
            assert sched.poll() is None, "the scheduler exited"
            assert time.monotonic() < deadline, "the scheduler did not start in 20 s"
            time.sleep(0.1)
        address = json.loads(file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        cluster = Cluster(address, sched)
        for i in range(n_workers):
            w = subprocess.Popen(
                [
                    *(DASK, "worker", address, "--nthreads", "1", "--no-nanny", "--no-dashboard"),
                    *("--host", "127.0.0.1", "--local-directory", str(tmp / f"w{i}"), "--death-timeout", "30"),
                ],
                stdout=log,
                stderr=subprocess.STDOUT,
                cwd=tmp,
            )
            procs.append(w)
            cluster.workers.append(w)
        yield cluster
    finally:
        _stop(procs)
        log.close()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cluster]:
    """A scheduler and two workers shared by the tests that do not harm them."""
    yield from _start_cluster(tmp_path_factory.mktemp("dask"), 2)


@pytest.fixture(scope="module")
def rollout_local() -> dict[str, Any]:
    """The rollout's JSON from local processes (`--jobs 2`), the reference of the cluster runs."""
    return _local([*ROLLOUT, "--jobs", "2"])


def _local(args: list[str]) -> dict[str, Any]:
    """The command's JSON run in this process (local work items), without its wall time."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main([*args, "--json"]) == 0
    record: dict[str, Any] = json.loads(out.getvalue().splitlines()[-1])
    record.pop("wall_s")
    return record


def _remote(args: list[str], cluster: Cluster) -> dict[str, Any]:
    """The command's JSON run as a `tandem` subprocess with `--cluster`, without its wall time."""
    done = subprocess.run(
        [TANDEM, *args, "--json", "--cluster", cluster.address],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    out: dict[str, Any] = json.loads(done.stdout.splitlines()[-1])
    out.pop("wall_s")
    return out


def test_verify_same_json_locally_and_on_the_cluster(cluster: Cluster) -> None:
    one = _local([*VERIFY, "--jobs", "1"])
    assert _local([*VERIFY, "--jobs", "2"]) == one
    assert _remote(VERIFY, cluster) == one
    assert [p["primitive"] for p in one["primitives"]] == ["x+", "theta+"]


def test_synthesize_same_json_and_file_locally_and_on_the_cluster(cluster: Cluster, tmp_path: Path) -> None:
    # One motion, a small budget: 8 candidates, rounds of 16 and 16 samples, each candidate a work item.
    args = ["synthesize", "--motions", "x-", "--samples", "16", "--budget-s", "10", "--seed", "2"]
    here, there = tmp_path / "here.toml", tmp_path / "there.toml"
    local = _local([*args, "--out", str(here), "--jobs", "2"])
    remote = _remote([*args, "--out", str(there)], cluster)
    local.pop("out")
    remote.pop("out")
    assert remote == local
    assert local["motions"][0]["candidates_per_round"] == [8, 8, 6]
    # The files differ only where they name themselves (the verify command in their header).
    assert there.read_text().replace("there.toml", "here.toml") == here.read_text()


def test_rollout_same_json_locally_and_on_the_cluster(cluster: Cluster, rollout_local: dict[str, Any]) -> None:
    assert _remote(ROLLOUT, cluster) == rollout_local
    assert [r["trial"] for r in rollout_local["results"]] == list(range(TRIALS))


def test_a_lost_worker_changes_nothing(tmp_path: Path, rollout_local: dict[str, Any]) -> None:
    from distributed import Client

    for cluster in _start_cluster(tmp_path, 2):
        with Client(cluster.address, timeout=10, set_as_default=False) as watch:  # type: ignore[no-untyped-call]
            watch.wait_for_workers(2, timeout=30)
            pids: dict[str, int] = watch.run(os.getpid)
            mine = {w.pid for w in cluster.workers}
            assert set(pids.values()) == mine
            run = subprocess.Popen(
                [TANDEM, *ROLLOUT, "--json", "--cluster", cluster.address],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            try:
                # Kill a worker that is computing once a few of the trials (~1 s each) have finished: the
                # scheduler forgets a trial once the command has gathered its result.
                deadline = time.monotonic() + 60
                victim, seen = None, 0
                while victim is None:
                    assert run.poll() is None, "the run ended before a worker could be killed"
                    assert time.monotonic() < deadline
                    known = watch.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks))
                    seen = max(seen, known)
                    busy = [w for w, keys in watch.processing().items() if keys]
                    if seen == TRIALS and known <= TRIALS - 2 and busy:
                        victim = pids[busy[0]]
                    else:
                        time.sleep(0.05)
                os.kill(victim, signal.SIGKILL)
                out, err = run.communicate(timeout=120)
            finally:
                if run.poll() is None:
                    run.kill()
                    run.wait()
            assert run.returncode == 0, err
            assert len(watch.scheduler_info()["workers"]) == 1
        remote = json.loads(out.splitlines()[-1])
        remote.pop("wall_s")
        assert remote == rollout_local


def test_an_unreachable_scheduler_is_an_error_not_a_hang(capsys: pytest.CaptureFixture[str]) -> None:
    started = time.monotonic()
    # Port 9 (discard) on loopback: nothing listens there.
    assert main(["verify", "x+", "--samples", "5", "--cluster", "tcp://127.0.0.1:9"]) == 2
    assert time.monotonic() - started < 2 * work_pool.CONNECT_TIMEOUT_S
    assert "tandem: error: cannot reach the Dask scheduler at tcp://127.0.0.1:9: " in capsys.readouterr().err


def test_a_server_that_is_not_dask_is_an_error(capsys: pytest.CaptureFixture[str]) -> None:
    with socket.create_server(("127.0.0.1", 0)) as server:
        port = server.getsockname()[1]

        def answer() -> None:
            conn, _ = server.accept()  # the TCP probe
            conn.close()
            conn, _ = server.accept()  # the handshake
            with conn:
                conn.sendall(b"HTTP/1.1 400 Bad Request\r\n\r\n")

        thread = threading.Thread(target=answer, daemon=True)
        thread.start()
        started = time.monotonic()
        assert main(["verify", "x+", "--samples", "5", "--cluster", f"tcp://127.0.0.1:{port}"]) == 2
        assert time.monotonic() - started < 2 * work_pool.CONNECT_TIMEOUT_S
        thread.join(timeout=5)
    err = capsys.readouterr().err
    assert f"tandem: error: cannot reach the Dask scheduler at tcp://127.0.0.1:{port}: " in err


@pytest.mark.parametrize("address", ["127.0.0.1:8786", "http://host:8786", "tcp://", "tcp://host:0", "tcp://a b:1"])
def test_a_malformed_address_is_refused_while_parsing(address: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        main(["verify", "--cluster", address])
    assert stop.value.code == 2
    assert "argument --cluster: expected a Dask scheduler address" in capsys.readouterr().err


def test_jobs_and_cluster_exclude_each_other(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        main(["trials", "tests/data/tiny_task.toml", "--jobs", "2", "--cluster", "tcp://127.0.0.1:8786"])
    assert stop.value.code == 2
    assert "not allowed with argument" in capsys.readouterr().err


def test_the_work_items_pickle_by_reference() -> None:
    """What a worker receives: each command's work item pickles, its function by module and name (so a worker
    needs Tandem installed, not this process's code), and computes the same after the round trip."""
    import functools
    import pickle

    import cloudpickle  # type: ignore[import-untyped]

    from messages.scenario import ContactSpec, PrimitiveSpec
    from planner.synthesis import evaluate_candidate
    from tandem.cli.commands import rollout, trials, verify
    from tandem.config.scenario_file import load_scenario
    from tandem.task.model import prepare_task

    scenario = load_scenario(SHIPPED_DIR / "l_shape.toml")
    task = load_scenario(REPO / "tests" / "data" / "tiny_task.toml")
    items: list[functools.partial[Any]] = [
        functools.partial(verify._rollout_item, scenario, 8, 0, None),
        functools.partial(rollout._trial, scenario, "x+", 0.3, 0, None),
        functools.partial(trials._run, task, prepare_task(task, 0), 0),
        functools.partial(evaluate_candidate, scenario, 8, 0, True),
    ]
    for item in items:
        for dumps in (pickle.dumps, cloudpickle.dumps):
            data = dumps(item)
            assert item.func.__module__.encode() in data
            assert pickle.loads(data).func is item.func
    again = pickle.loads(cloudpickle.dumps(items[0]))
    shipped, here = again(("x+", 0, 8)), items[0](("x+", 0, 8))
    assert shipped.final_pose.tolist() == here.final_pose.tolist()
    assert shipped.cause.tolist() == here.cause.tolist()
    candidate = (
        0,
        PrimitiveSpec("x+", "translation", (ContactSpec(5, 0.9, 0.1, 0.0), ContactSpec(5, 0.1, 0.1, 0.0)), 1.0),
    )
    assert pickle.loads(cloudpickle.dumps(items[3]))(candidate) == items[3](candidate)
