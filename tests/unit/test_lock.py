"""The lock's helpers (tools/lock.py): uv's bootstrap line, and the venv compared with uv.lock (issue 21 §1)."""

from __future__ import annotations

import importlib.metadata
import importlib.util
import subprocess
import sys
from pathlib import Path
from types import ModuleType

REPO = Path(__file__).resolve().parents[2]


def _lock_tool() -> ModuleType:
    spec = importlib.util.spec_from_file_location("lock_tool", REPO / "tools" / "lock.py")
    assert spec is not None
    assert spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_bootstrap_line_names_the_installed_uv_with_every_wheel_hash() -> None:
    line = _lock_tool().bootstrap_requirement()
    name, *hashes = line.split()
    assert name == f"uv=={importlib.metadata.version('uv')}"
    assert len(hashes) >= 5  # uv publishes a wheel per platform; every one is allowed, by hash
    assert all(h.startswith("--hash=sha256:") and len(h) == len("--hash=sha256:") + 64 for h in hashes)


def test_this_venv_holds_exactly_the_locked_packages() -> None:
    """What `make lint` checks: on a clean clone, the venv make setup built equals the lock."""
    proc = subprocess.run(
        [sys.executable, str(REPO / "tools" / "lock.py"), "check-venv", "--json"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert '"equal": true' in proc.stdout.splitlines()[-1]


def test_compare_names_every_kind_of_difference() -> None:
    compare = _lock_tool().compare
    locked = {"numpy": "2.4.6", "scipy": "1.17.1", "uv": "0.13.15"}
    installed = {"numpy": "2.4.6", "scipy": "1.18.0", "six": "1.17.0"}
    problems = compare(locked, installed, ["shapely @ file:///tmp/shapely.whl"])
    assert problems == [
        "unpinned: shapely @ file:///tmp/shapely.whl",
        "missing: uv==0.13.15 (locked)",
        "extra: six==1.17.0 (not in the lock)",
        "different: scipy==1.18.0 installed, 1.17.1 locked",
    ]
    assert compare(locked, dict(locked), []) == []


def test_a_build_pin_the_lock_does_not_hold_is_reported(tmp_path: Path) -> None:
    tool = _lock_tool()
    assert tool.build_pins_disagreeing() == []
    pyproject = tmp_path / "pyproject.toml"
    pyproject.write_text('[tool.uv]\nbuild-constraint-dependencies = ["setuptools==1.0", "wheel==0.45"]\n')
    problems = tool.build_pins_disagreeing(pyproject)
    assert len(problems) == 2
    assert "setuptools==1.0" in problems[0]
    assert "wheel" in problems[1]
    assert "not at all" in problems[1]
