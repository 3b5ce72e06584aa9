"""A sim run's credentials directory: private, and gone even when its run was killed before cleaning up."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from tandem.bus.certificates import make_cell_keys
from tandem.bus.security import (
    CREDENTIALS_ENV,
    RUN_DIR_PREFIX,
    RunCredentials,
    SecurityError,
    _process_identity,
    credentials_from_environment,
    remove_stale_runs,
)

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


def test_a_child_reads_its_own_credentials_once_from_a_pipe_and_nothing_else(tmp_path: Path) -> None:
    """Issue 25, least privilege: what `Children.start` hands a child (`fd:N`), read by a real child process."""
    creds = RunCredentials.create(["r1", "r2"], parent=tmp_path)
    try:
        read, write = os.pipe()
        os.write(write, creds.secret_for("r1"))
        os.close(write)
        probe = (
            "from tandem.bus.security import credentials_from_environment as c; a = c(); b = c();"
            "print(a.user, a.password == b.password, len(a.password))"
        )
        env = {**os.environ, CREDENTIALS_ENV: f"fd:{read}"}
        out = subprocess.run(
            [sys.executable, "-c", probe], env=env, pass_fds=(read,), capture_output=True, text=True, check=True
        )
        os.close(read)
        assert out.stdout.split() == ["r1", "True", str(len(creds.passwords["r1"]))]
        creds.forget_dictionary()
        assert [p.name for p in creds.directory.iterdir()] == ["owner"]  # no file holds a password
    finally:
        creds.remove()


def test_a_credentials_path_that_is_a_fifo_or_readable_by_others_is_refused_at_once(tmp_path: Path) -> None:
    fifo = tmp_path / "creds.fifo"
    os.mkfifo(fifo)
    with pytest.raises(SecurityError, match="must be a regular file \\(this is a FIFO\\)"):
        credentials_from_environment({CREDENTIALS_ENV: str(fifo)})  # would block in open() if it were read
    shared = tmp_path / "creds.json"
    shared.write_text(json.dumps({"user": "r1", "password": "x"}))
    shared.chmod(0o644)
    with pytest.raises(SecurityError, match="readable by their owner only \\(mode -rw-r--r--\\)"):
        credentials_from_environment({CREDENTIALS_ENV: str(shared)})
    with pytest.raises(SecurityError, match="fd:9999: cannot read the bus credentials"):
        credentials_from_environment({CREDENTIALS_ENV: "fd:9999"})


def test_tandem_keys_makes_its_directory_private_and_refuses_a_date_past_9999(tmp_path: Path) -> None:
    directory = tmp_path / "keys"
    directory.mkdir(mode=0o755)
    directory.chmod(0o755)
    make_cell_keys(directory, ["coordinator"], days=30)
    assert stat.S_IMODE(directory.stat().st_mode) == 0o700
    with pytest.raises(SecurityError, match=r"at most 2000000 .*year 9999"):
        make_cell_keys(tmp_path / "later", ["coordinator"], days=10**9)
    assert not (tmp_path / "later").exists()
