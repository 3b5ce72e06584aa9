"""A sim run's credentials directory: private, and gone even when its run was killed before cleaning up."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from tandem.bus.security import RUN_DIR_PREFIX, RunCredentials, _process_identity, remove_stale_runs

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="process start times from /proc")


def _left_behind(parent: Path, name: str, owner: dict[str, int] | None) -> Path:
    directory = parent / f"{RUN_DIR_PREFIX}{name}"
    directory.mkdir(mode=0o700)
    (directory / "users").write_text("r1:secret\n")
    if owner is not None:
        (directory / "owner").write_text(json.dumps(owner))
    return directory


def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_a_new_run_removes_what_killed_runs_left_and_keeps_the_rest(tmp_path: Path) -> None:
    me = _process_identity(os.getpid())
    assert me is not None
    live = RunCredentials.create(parent=tmp_path)
    killed = _left_behind(tmp_path, "killed", {"pid": _dead_pid(), "start": 0})
    reused = _left_behind(tmp_path, "reused", {"pid": os.getpid(), "start": me["start"] + 1})
    unknown = _left_behind(tmp_path, "unknown", None)
    fresh = RunCredentials.create(parent=tmp_path)
    assert not killed.exists()
    assert not reused.exists()  # its pid now belongs to another process (this one)
    assert unknown.exists()
    assert live.directory.exists()
    assert fresh.directory.exists()
    assert stat.S_IMODE(fresh.directory.stat().st_mode) == 0o700
    assert stat.S_IMODE((fresh.directory / "owner").stat().st_mode) == 0o600
    assert remove_stale_runs(tmp_path) == []
    live.remove()
    fresh.remove()
    assert sorted(p.name for p in tmp_path.iterdir()) == [unknown.name]
