"""`tandem daemon --realtime`: every thread of the daemon under SCHED_FIFO, memory locked; a clear refusal."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from sim_backend.create2_emulator import Create2Emulator
from tandem.bus.session import router
from tandem.run.host import daemon_command
from tandem.run.sim import SIM_TRACKING_TIMEOUT_S

REPO = Path(__file__).resolve().parents[2]
TINY = REPO / "tests" / "data" / "tiny_task.toml"
DRIVE_DIRECT = 145
SCHED_FIFO = 1  # the policy field of /proc/<pid>/task/<tid>/stat


def _permitted() -> bool:
    """This user may use SCHED_FIFO and lock its memory (asked in a throw-away process)."""
    probe = "from tandem.cell.realtime import make_realtime; make_realtime(1)"
    return subprocess.run([sys.executable, "-c", probe], capture_output=True, check=False, cwd=REPO).returncode == 0


def _daemon(port: str, locators: list[str], *extra: str) -> list[str]:
    return [*daemon_command(TINY, [], "r1", "r2", port, locators, "rt", SIM_TRACKING_TIMEOUT_S), *extra]


def _policies(pid: int) -> dict[str, tuple[int, int]]:
    """(policy, real-time priority) of every thread, by thread name."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
        except FileNotFoundError:  # a thread that ended since the listing (Zenoh's come and go)
            continue
        name = stat[stat.index("(") + 1 : stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2 :].split()
        out[f"{name}/{tid}"] = (int(fields[38]), int(fields[37]))  # fields 41 and 40 of proc(5), after pid, comm
    return out


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SCHED_FIFO and /proc are Linux")
def test_every_daemon_thread_runs_under_sched_fifo_with_memory_locked() -> None:
    if not _permitted():
        pytest.skip("this user may not use SCHED_FIFO or lock memory (no CAP_SYS_NICE/CAP_IPC_LOCK, no limits)")
    emu = Create2Emulator()
    with router() as bus:
        proc = subprocess.Popen(_daemon(emu.port, bus.locators(), "--realtime", "20"), stderr=subprocess.PIPE)
        try:
            assert emu.wait_for(DRIVE_DIRECT, 1, timeout_s=30.0), "the daemon never woke the base"
            policies = _policies(proc.pid)
            status = Path(f"/proc/{proc.pid}/status").read_text()
        finally:
            proc.terminate()
            proc.wait(timeout=10)
            emu.close()
    assert len(policies) >= 4, policies  # main, watchdog, the driver's reader, Zenoh's runtime threads
    assert all(p == (SCHED_FIFO, 20) for p in policies.values()), policies
    locked_kb = int(next(line.split()[1] for line in status.splitlines() if line.startswith("VmLck:")))
    assert locked_kb > 10_000  # the interpreter, numpy and Zenoh: tens of MB, all resident
    assert proc.returncode == 0


def test_an_impossible_priority_is_refused_before_anything_starts() -> None:
    emu = Create2Emulator()
    try:
        done = subprocess.run(
            _daemon(emu.port, ["tcp/127.0.0.1:9"], "--realtime", "0"),
            check=False,
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        emu.close()
    assert done.returncode == 2
    assert "--realtime 0" in done.stderr
    assert "within [1, 99]" in done.stderr
    assert emu.count(DRIVE_DIRECT) == 0  # the base was never woken


def test_the_hardware_sections_priority_reaches_the_daemons_it_starts() -> None:
    with_rt = daemon_command(TINY, [], "r1", "r2", "/dev/ttyUSB0", ["tcp/127.0.0.1:7447"], "lab", 0.25, realtime=50)
    without = daemon_command(TINY, [], "r1", "r2", "/dev/ttyUSB0", ["tcp/127.0.0.1:7447"], "lab", 0.25)
    assert with_rt[with_rt.index("--realtime") + 1] == "50"
    assert "--realtime" not in without
