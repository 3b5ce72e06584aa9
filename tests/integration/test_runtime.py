"""The whole runtime in the simulated backend: router, coordinator, two daemons on ptys, the sim cell.

Real processes, real Zenoh sessions on loopback, real pseudo-terminals; faults are injected the way they happen
(a daemon killed, the tracker silent, an e-stop, SIGTERM) and the robots must stop.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from logs.reader import scan_log
from messages.control import WheelCommand
from messages.runtime import EStop
from messages.scenario import Scenario
from tandem.bus.security import RUN_DIR_PREFIX, BusSecurity, remove_stale_runs
from tandem.bus.session import client
from tandem.config.scenario_file import load_scenario
from tandem.run.host import RunningCell, RunSummary
from tandem.run.sim import SIM_TRACKING_TIMEOUT_S, run_sim
from tandem.task.model import TaskModel
from tests.integration.intruders import FORGED_DISTANCE_M, Intruders
from tests.integration.waiting import wait_for

REPO = Path(__file__).resolve().parents[2]
TINY = REPO / "tests" / "data" / "tiny_task.toml"
SPEED = 4.0


@pytest.fixture(scope="module")
def tiny(tiny_task: tuple[Scenario, TaskModel]) -> tuple[Scenario, TaskModel]:
    return tiny_task


class Commands:
    """Every wheel command the daemons published, with the wall time it arrived here."""

    def __init__(self, cell: RunningCell) -> None:
        self.lock = threading.Lock()
        self.seen: dict[str, list[tuple[float, WheelCommand]]] = {"r1": [], "r2": []}
        for rid in self.seen:
            cell.bus.subscribe(cell.keys.robot(rid, "cmd"), WheelCommand, self._on)

    def _on(self, _key: str, cmd: WheelCommand) -> None:
        with self.lock:
            self.seen[cmd.robot].append((time.monotonic(), cmd))

    def moving(self, rid: str, n: int = 10) -> bool:
        with self.lock:
            return sum(1 for _, c in self.seen[rid] if abs(c.left_m_s) + abs(c.right_m_s) > 0.02) >= n

    def first_zero_after(self, rid: str, t: float) -> float | None:
        with self.lock:
            for when, c in self.seen[rid]:
                if when >= t and c.left_m_s == 0.0 and c.right_m_s == 0.0:
                    return when
        return None

    def all_zero_after(self, rid: str, t: float) -> bool:
        with self.lock:
            later = [c for when, c in self.seen[rid] if when > t]
        return all(c.left_m_s == 0.0 and c.right_m_s == 0.0 for c in later)


def run_with_fault(
    tiny: tuple[Scenario, TaskModel], cell_name: str, fault: Callable[[RunningCell], None]
) -> tuple[RunSummary, Commands, dict[str, float]]:
    """Run the tiny task; once both robots move, inject `fault` and note when."""
    scenario, model = tiny
    box: dict[str, object] = {}
    times: dict[str, float] = {}

    def on_ready(cell: RunningCell) -> None:
        cmds = Commands(cell)
        box["cmds"] = cmds

        def inject() -> None:
            if wait_for(lambda: cmds.moving("r1") and cmds.moving("r2"), timeout=60.0):
                times["fault"] = time.monotonic()
                fault(cell)

        threading.Thread(target=inject, daemon=True).start()

    summary = run_sim(scenario, TINY, [], model, 0, SPEED, cell_name, on_ready)
    assert "fault" in times, "the robots never started moving"
    cmds = box["cmds"]
    assert isinstance(cmds, Commands)
    return summary, cmds, times


def test_the_task_runs_end_to_end_through_zenoh_and_ptys(tiny: tuple[Scenario, TaskModel]) -> None:
    scenario, model = tiny
    intruders = Intruders()  # an uninvited session and an unauthorised one try to drive r1 throughout
    # At four times the other runs' speed (the demo runs at 20x; the clock is held, so only the wall time
    # changes): 65 s at 4x, 29 s at 8x.
    try:
        summary = run_sim(scenario, TINY, [], model, 0, 4 * SPEED, "e2e", intruders.attach)
    finally:
        intruders.stop()
    assert intruders.refused == [True]
    assert intruders.exposed == [], "a password of the run where another process could read it"
    assert set(intruders.pipes) == {"sim", "r1", "r2"}
    assert all(v.startswith("fd:") for v in intruders.pipes.values()), intruders.pipes
    assert intruders.attempts > 20, "the forged schedules were never sent"
    assert intruders.seen, "no schedule of the coordinator's was seen"
    assert all(s.distance_m != FORGED_DISTANCE_M for s in intruders.seen)
    assert summary.success, summary.to_json()
    assert summary.outcome == "goal"
    assert summary.primitives >= 1
    assert summary.final_error_m <= 0.08
    assert not summary.obstacle_contact
    assert summary.daemons == {"r1": 0, "r2": 0}, "both daemons ended cleanly on SIGTERM"
    # 25 Hz control of the cell clock, reported at 2 Hz: the last report covers all but the last half second.
    assert set(summary.control_loop) == {"r1", "r2"}
    for loop in summary.control_loop.values():
        assert loop["period_ms"] == 40.0
        assert loop["ticks"] >= 0.9 * 25 * summary.sim_time_s
        assert 0.0 < loop["p50_ms"] <= loop["p99_ms"] <= loop["max_ms"]


def test_killing_a_daemon_mid_primitive_stops_the_other_robot_within_300_ms(
    tiny: tuple[Scenario, TaskModel],
) -> None:
    summary, cmds, times = run_with_fault(tiny, "kill", lambda cell: cell.daemons["r1"].kill())
    stopped = cmds.first_zero_after("r2", times["fault"])
    assert stopped is not None
    print(f"kill r1 -> r2 zero command after {1e3 * (stopped - times['fault']):.0f} ms")
    assert stopped - times["fault"] < 0.3
    assert cmds.all_zero_after("r2", stopped + 0.05)
    assert summary.outcome.startswith("aborted: robot r1 lost")
    assert not summary.success
    assert summary.daemons["r1"] == -signal.SIGKILL
    assert summary.daemons["r2"] == 0


def test_a_silent_tracker_stops_both_robots(tiny: tuple[Scenario, TaskModel]) -> None:
    summary, cmds, times = run_with_fault(tiny, "notrack", lambda cell: cell.sim.send_signal(signal.SIGUSR1))
    for rid in ("r1", "r2"):
        stopped = cmds.first_zero_after(rid, times["fault"])
        assert stopped is not None, rid
        print(f"tracker silent -> {rid} zero command after {1e3 * (stopped - times['fault']):.0f} ms")
        assert stopped - times["fault"] < SIM_TRACKING_TIMEOUT_S + 0.3
        assert cmds.all_zero_after(rid, stopped + 0.05)
    assert summary.outcome.startswith("aborted:")
    assert "tracker" in summary.outcome or "stale tracking" in summary.outcome


def test_an_estop_stops_both_robots_within_300_ms(tiny: tuple[Scenario, TaskModel]) -> None:
    def press(cell: RunningCell) -> None:
        # From an operator's own authenticated session, as a person's e-stop tool sends it; the payload's
        # `source` claims to be the coordinator, but the stop records the identity the router authenticated.
        assert cell.credentials is not None
        with client(cell.bus.locators(), BusSecurity(credentials=cell.credentials.credentials("operator"))) as op:
            op.publish(cell.keys.estop_from("operator"), EStop(0, "coordinator", "button"))
            time.sleep(0.3)

    summary, cmds, times = run_with_fault(tiny, "estop", press)
    for rid in ("r1", "r2"):
        stopped = cmds.first_zero_after(rid, times["fault"])
        assert stopped is not None, rid
        print(f"e-stop -> {rid} zero command after {1e3 * (stopped - times['fault']):.0f} ms")
        assert stopped - times["fault"] < 0.3
        assert cmds.all_zero_after(rid, stopped + 0.05)
    assert summary.outcome == "aborted: e-stop from operator: button"
    assert math.isfinite(summary.final_error_m)


def test_a_lost_serial_port_aborts_the_task_and_stops_the_other_robot(tiny: tuple[Scenario, TaskModel]) -> None:
    summary, cmds, times = run_with_fault(tiny, "unplug", lambda cell: cell.sim.send_signal(signal.SIGHUP))
    stopped = cmds.first_zero_after("r2", times["fault"])
    assert stopped is not None
    print(f"r1 unplugged -> r2 zero command after {1e3 * (stopped - times['fault']):.0f} ms")
    assert stopped - times["fault"] < 0.5
    assert cmds.all_zero_after("r2", stopped + 0.05)
    assert summary.outcome.startswith("aborted: robot r1 stopped:")
    assert "lost" in summary.outcome or "disconnected" in summary.outcome
    assert summary.daemons == {"r1": 0, "r2": 0}, "a lost port is reported, not a crash"


def _cell_processes(cell: str) -> list[int]:
    out = subprocess.run(["pgrep", "-f", f"cell {cell}"], capture_output=True, text=True, check=False)
    return [int(p) for p in out.stdout.split() if int(p) != os.getpid()]


def _ps(pids: list[int]) -> str:
    if not pids:
        return ""
    out = subprocess.run(
        ["ps", "-o", "pid,stat,etime,args", "-p", ",".join(map(str, pids))], capture_output=True, text=True, check=False
    )
    return out.stdout


def test_sigkill_to_tandem_run_takes_its_sim_cell_and_daemons_with_it(tmp_path: Path) -> None:
    # SIGKILL gives the run no chance to stop its children: they must notice on their own (PR_SET_PDEATHSIG).
    cmd = [sys.executable, "-m", "tandem.cli", "run", str(TINY), "--cell", "sigkill", "--speed", str(SPEED)]
    cmd += ["--no-log"]
    env = {**os.environ, "TMPDIR": str(tmp_path)}  # the run's credentials directory goes here
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, text=True, env=env)
    try:
        assert wait_for(lambda: len(_cell_processes("sigkill")) >= 4, timeout=90.0)
        children = [p for p in _cell_processes("sigkill") if p != proc.pid]
        assert len(children) >= 3
        proc.kill()
        proc.wait(timeout=10)
        # Each child's own shutdown (threads joined with 2 s timeouts, its Zenoh session closed on a dead
        # router) took up to ~15 s once on a loaded clean-clone run: 30 s, and say who lingers if it is not met.
        assert wait_for(lambda: not _cell_processes("sigkill"), timeout=30.0), _ps(_cell_processes("sigkill"))
        # The killed run could not delete its credentials; the next run's start does.
        left = sorted(tmp_path.glob(f"{RUN_DIR_PREFIX}*"))
        assert len(left) == 1
        assert remove_stale_runs(tmp_path) == left
        assert not left[0].exists()
    finally:
        proc.kill()
        proc.wait(timeout=10)
        for pid in _cell_processes("sigkill"):
            os.kill(pid, signal.SIGKILL)


def test_sigterm_to_tandem_run_leaves_nothing_running_and_a_complete_log(tmp_path: Path) -> None:
    log = tmp_path / "interrupted.mcap"
    cmd = [sys.executable, "-m", "tandem.cli", "run", str(TINY), "--cell", "sigterm", "--speed", str(SPEED)]
    cmd += ["--log", str(log)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def commanded() -> bool:
        # The log, read while it is written (chunks close every second): both robots' commands in it.
        return log.exists() and {f"tandem/sigterm/robot/{r}/cmd" for r in ("r1", "r2")} <= {
            c.topic for c in scan_log(log).channels.values()
        }

    try:
        # The run, the sim cell and both daemons carry `--cell sigterm` on their command lines.
        assert wait_for(lambda: len(_cell_processes("sigterm")) >= 4, timeout=90.0)
        assert wait_for(commanded, timeout=60.0, step=0.25), "the robots were never commanded"
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
        assert proc.returncode == 130
        assert wait_for(lambda: not _cell_processes("sigterm"), timeout=10.0), _cell_processes("sigterm")
        # The interrupted run's log was closed properly (footer, summary), up to the stop it caused.
        scan = scan_log(log)
        assert scan.complete, scan.stopped_at
        topics = {c.topic for c in scan.channels.values()}
        assert {"tandem/sigterm/tracker/frame", "tandem/sigterm/estop/coordinator"} <= topics, sorted(topics)
        assert scan.metadata["manifest"]["backend"] == "sim"
    finally:
        proc.kill()
        proc.wait(timeout=10)
        for pid in _cell_processes("sigterm"):
            os.kill(pid, signal.SIGKILL)


def test_trials_through_the_runtime_seed_each_run_as_the_lockstep_trials_do(tiny: tuple[Scenario, TaskModel]) -> None:
    from tandem.cli.commands.trials import run_all, summarize

    overrides = ("tracking.max_primitives=1",)
    scenario = load_scenario(TINY, overrides)
    model = tiny[1]  # the primitive limit changes no plan
    results = run_all(scenario, model, 2, 0, 2, False, runtime=(TINY, overrides, 20.0))
    assert [r.run for r in results] == [0, 1]
    assert all(len(r.primitives) == 1 and r.outcome == "primitive_limit" for r in results), results
    # Run 1's world is seeded apart from run 0's (as lockstep run 1 is): another parking, another final pose.
    assert results[0].final_error_m != results[1].final_error_m
    summary = summarize(results, 1.0)
    assert summary["runs"] == 2
    assert summary["outcomes"] == {"primitive_limit": 2}
