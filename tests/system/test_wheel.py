"""The wheel stands outside the repository (issue 21 §2): built, installed into a fresh venv, run elsewhere.

The quick form of `tools/wheel_check.py` (the commands that compile no kernels; `make wheel-check` runs the
rest: verify, plan and a whole run from the wheel).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.timeout(300)
def test_the_wheel_installs_and_runs_from_outside_the_repository() -> None:
    proc = subprocess.run(
        [sys.executable, str(REPO / "tools" / "wheel_check.py"), "--quick", "--json"],
        capture_output=True,
        text=True,
        timeout=280,
        check=False,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["contents"]["problems"] == []
    assert result["contents"]["top_level"] == [
        "crosscheck", "drivers", "estimator", "executor", "geometry", "logs", "messages", "planner", "sim_backend",
        "tandem",
    ]  # fmt: skip
    assert {"assembly", "l_shape", "t_shape_synth", "lab_hardware"} <= set(result["contents"]["scenarios"])
    assert "/venv/" in result["imported_from"]
    assert not result["imported_from"].startswith(str(REPO))
    assert [s["exit"] for s in result["steps"]] == [0, 0, 0]
    assert result["wheel"].startswith("tandem_push-")
