"""A child of a run ends when the run is gone, even when its own shutdown hangs."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
# The child ignores SIGTERM (a shutdown that hangs) and waits forever; its run is the intermediate process.
_CHILD = """
import signal, time
from tandem.cell.lifetime import die_with_parent
signal.signal(signal.SIGTERM, lambda *_: None)
die_with_parent(grace_s=1.0)
print("ready", flush=True)
time.sleep(600)
"""
_RUN = """
import os, subprocess, sys, time
from tandem.cell.lifetime import child_environment
child = subprocess.Popen([sys.executable, "-c", sys.argv[1]], env=child_environment(), stdout=subprocess.PIPE,
                         text=True)
assert child.stdout is not None and child.stdout.readline().strip() == "ready"
print(child.pid, flush=True)
time.sleep(600)
"""


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return True
    return state in ("Z", "X")  # exited, not (yet) reaped by its new parent


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc")
def test_a_child_whose_shutdown_hangs_exits_after_the_grace_once_its_run_is_killed() -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    run = subprocess.Popen(
        [sys.executable, "-c", _RUN, _CHILD],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    child = 0
    try:
        assert run.stdout is not None
        child = int(run.stdout.readline())
        time.sleep(1.5)
        assert not _gone(child), "the child ended while its run was alive"
        run.kill()
        run.wait(timeout=10)
        killed = time.monotonic()
        while not _gone(child) and time.monotonic() - killed < 15.0:
            time.sleep(0.1)
        waited = time.monotonic() - killed
        # It ignored the SIGTERM; the watcher notices within its 0.5 s poll and ends it 1 s (its grace) later.
        assert _gone(child), f"the child still runs {waited:.1f} s after its run was killed"
        assert waited >= 1.0
    finally:
        run.kill()
        run.wait(timeout=10)
        if child and not _gone(child):
            os.kill(child, signal.SIGKILL)
