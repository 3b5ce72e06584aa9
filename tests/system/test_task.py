"""The whole task in the lockstep simulated world: the tracker keeps the true part in the E_p tube on straight
and L-bent paths, and the `plan` and `trials` commands report what they promise."""

from __future__ import annotations

import dataclasses
import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from messages.scenario import Scenario, TaskSpec, WorkspaceSpec
from planner.path_planning import PartPath
from planner.rotation_envelope import RotationEnvelope, rotation_envelope
from planner.tracking import distance_to_polyline
from tandem.cli.main import main
from tandem.config.scenario_file import load_scenario
from tandem.lockstep.trials import run_task
from tandem.task.model import TaskModel, prepare_task
from tests.conftest import REPO

SHORT = REPO / "tests" / "data" / "short_task.toml"


@pytest.fixture(scope="module")
def envelopes(scenario: Scenario) -> dict[str, RotationEnvelope]:
    return {name: rotation_envelope(scenario, name, 60, 0) for name in ("theta+", "theta-")}


def _open_floor(scenario: Scenario, start: tuple[float, float, float], goal: tuple[float, float, float]) -> Scenario:
    task = TaskSpec(start=start, goal=goal, E_p_m=0.2, goal_tolerance_m=0.08, goal_tolerance_rad=math.radians(8.0))
    return dataclasses.replace(
        scenario, task=task, workspace=WorkspaceSpec(bounds_m=(-3.0, -3.0, 6.0, 6.0), obstacles=())
    )


@pytest.mark.parametrize(
    ("label", "states"),
    [
        ("straight", ((0.0, 0.0, 0.0), (2.0, 0.0, 0.0))),
        ("L-bent", ((0.0, 0.0, 0.0), (1.2, 0.0, 0.0), (1.2, 1.2, 0.0))),
    ],
)
def test_the_part_stays_in_the_tube(
    scenario: Scenario,
    envelopes: dict[str, RotationEnvelope],
    label: str,
    states: tuple[tuple[float, float, float], ...],
) -> None:
    cell = _open_floor(scenario, states[0], states[-1])
    model = TaskModel(PartPath(states=states, planner="hand", planning_time_s=0.0), envelopes)
    result = run_task(cell, model, seed=0, run=0)
    assert result.outcome == "goal", result.outcome
    assert result.success
    assert result.final_error_m <= 0.08
    off = distance_to_polyline(result.trajectory[:, :2], np.array([s[:2] for s in states]))
    assert float(np.max(off)) <= 0.2, f"{label}: the part left the E_p tube by {float(np.max(off)) - 0.2:.3f} m"
    assert len(result.primitives) >= 2
    if label == "L-bent":
        used = {p.primitive for p in result.primitives if p.mode == "advance"}
        assert {"x+", "y+"} <= used


def test_plan_command_json_and_png(tmp_path: object, capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "plan.png"  # type: ignore[operator]
    assert main(["plan", str(SHORT), "--seed", "1", "--png", str(png), "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["path"][0] == pytest.approx([6.9, 1.7, 0.0])
    assert out["path"][-1] == pytest.approx([10.1, 1.6, 0.0])
    assert out["planning_time_s"] > 0.0
    assert out["nominal_outcome"] == "goal"
    assert out["primitives"], "the nominal plan has no primitives"
    first = out["primitives"][0]
    assert set(first) >= {"primitive", "distance", "start", "bounds"}
    assert set(first["bounds"]) == {"x", "y", "theta_deg", "frame_deg"}
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plan_command_refuses_a_goal_in_a_wall(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["plan", str(SHORT), "--set", "task.goal.x_m=5.65", "--json"])
    captured = capsys.readouterr()
    assert code == 2
    assert "tandem: infeasible: the goal pose (5.650, 1.600, 0.0°)" in captured.err
    assert captured.out == ""  # no half plan


def test_trials_command_summary(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["trials", str(SHORT), "--n", "2", "--jobs", "2", "--seed", "0", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["runs"] == 2
    assert out["success_rate"] == 1.0
    assert out["obstacle_contacts"] == 0
    assert out["model_violations"] == 0
    fe = out["final_error"]
    assert 0.0 <= fe["position_m"]["median"] <= fe["position_m"]["max"] <= 0.08
    assert 0.0 <= fe["heading_deg"]["median"] <= fe["heading_deg"]["max"] <= 8.0
    assert [r["run"] for r in out["results"]] == [0, 1]
    assert all(r["primitives"] for r in out["results"])


def test_robots_named_by_the_scenario_run_the_same_task() -> None:
    """Issue 21: robot ids come from the scenario's `[robot] ids`; renaming the robots changes no outcome."""
    default = load_scenario(SHORT)
    renamed = load_scenario(SHORT, ('robot.ids=["left", "right"]',))
    assert renamed.robot_ids == ("left", "right")
    model = prepare_task(default, 0)  # the path and envelopes do not depend on the robots' names
    a, b = run_task(default, model, 0, 0), run_task(renamed, model, 0, 0)
    assert b.final_error_m == a.final_error_m
    assert b.final_error_deg == a.final_error_deg
    assert b.primitives == a.primitives


def _running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


def _children(pid: int) -> set[int]:
    kids: set[int] = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            kids |= {int(k) for k in (task / "children").read_text().split()}
        except FileNotFoundError:  # a thread that ended since the listing
            continue
    return kids


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="child processes are listed from /proc")
def test_sigterm_to_trials_ends_its_worker_processes_with_it() -> None:
    """Issue 25: SIGTERM to `tandem trials --jobs 2` left its workers running, parented to init."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "tandem.cli", "trials", str(SHORT), "--n", "8", "--jobs", "2"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        workers: set[int] = set()
        deadline = time.monotonic() + 120.0
        while len(workers) < 2 and time.monotonic() < deadline and proc.poll() is None:
            workers = _children(proc.pid)  # the pool's workers (and its resource tracker)
            time.sleep(0.1)
        assert len(workers) >= 2, "the trials never started their workers"
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, err[-2000:]
    assert "tandem: terminated (SIGTERM)" in err
    time.sleep(0.5)
    alive = [
        w for w in workers if Path(f"/proc/{w}/stat").exists() and Path(f"/proc/{w}/stat").read_text().split()[2] != "Z"
    ]
    assert alive == [], f"workers {alive} outlived their trials"
