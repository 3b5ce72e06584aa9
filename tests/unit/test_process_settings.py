"""Process-wide settings decided by the shell (issue 21 §2-3): numba's cache directory when nothing is writable."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from tandem.compute.process_settings import CACHE_ENV, numba_cache_dir


def _unwritable(tmp_path: Path) -> Path:
    # Under a regular file no directory can be made, even by root (mode bits would not stop root).
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    return blocker / "__pycache__"


def test_a_users_numba_cache_dir_is_left_alone(tmp_path: Path) -> None:
    env = {CACHE_ENV: "/somewhere/of/theirs"}
    assert numba_cache_dir(env, [_unwritable(tmp_path)], _unwritable(tmp_path)) is None
    assert env == {CACHE_ENV: "/somewhere/of/theirs"}


def test_writable_kernel_directories_keep_numbas_own_choice(tmp_path: Path) -> None:
    env: dict[str, str] = {}
    assert numba_cache_dir(env, [tmp_path / "sim" / "__pycache__", tmp_path / "planner" / "__pycache__"]) is None
    assert env == {}
    assert (tmp_path / "sim" / "__pycache__").is_dir()


def test_a_read_only_install_with_a_writable_user_cache_keeps_numbas_choice(tmp_path: Path) -> None:
    env: dict[str, str] = {}
    assert numba_cache_dir(env, [_unwritable(tmp_path)], tmp_path / "home" / ".cache" / "numba") is None
    assert env == {}


def test_nothing_writable_sends_the_cache_to_the_temporary_directory(tmp_path: Path) -> None:
    env: dict[str, str] = {}
    chosen = numba_cache_dir(env, [_unwritable(tmp_path)], _unwritable(tmp_path))
    expected = str(Path(tempfile.gettempdir()) / f"tandem-numba-{os.getuid()}")
    assert chosen == expected
    assert env == {CACHE_ENV: expected}
