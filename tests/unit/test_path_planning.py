"""The OMPL path planner: reproducible, every state and motion valid, infeasible requests refused clearly."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest

from geometry.part import PartGeometry
from messages.scenario import ObstacleSpec, Scenario
from planner.errors import PathPlanningError
from planner.path_planning import (
    BODY_AXES,
    check_path,
    correction_footprint,
    plan_path,
    planning_footprint,
    rotation_cost,
    translation_axes,
)
from planner.workspace import WorkspaceChecker
from tandem.config.scenario_file import load_scenario
from tandem.config.shipped import SHIPPED_DIR
from tests.conftest import REPO

ASSEMBLY = SHIPPED_DIR / "assembly.toml"
WAREHOUSE = SHIPPED_DIR / "warehouse.toml"


@pytest.fixture(scope="module")
def assembly() -> Scenario:
    return load_scenario(ASSEMBLY)


@pytest.mark.slow
def test_same_seed_same_path(assembly: Scenario) -> None:
    a = plan_path(assembly, 3)
    b = plan_path(assembly, 3)
    assert a.states == b.states
    c = plan_path(assembly, 4)
    assert c.states != a.states


@pytest.mark.parametrize("file", [ASSEMBLY, WAREHOUSE])
def test_every_state_and_motion_is_clear(file: object) -> None:
    scenario = load_scenario(file)  # type: ignore[arg-type]
    part = PartGeometry.from_spec(scenario.part)
    checker = WorkspaceChecker(scenario.workspace)  # type: ignore[arg-type]
    task = scenario.task
    assert task is not None
    for seed in (0, 1):
        path = plan_path(scenario, seed)
        assert path.states[0] == pytest.approx(task.start)
        assert path.states[-1] == pytest.approx(task.goal)
        assert path.room == "corrections"
        # The whole rotate–translate–rotate execution, at a finer step than the planner used.
        tight = planning_footprint(scenario, part)
        assert check_path(checker, tight, path.states, 0.01)
        assert check_path(checker, correction_footprint(scenario, part), path.states[:-1], 0.01)
        xmin, ymin, xmax, ymax = scenario.workspace.bounds_m  # type: ignore[union-attr]
        assert all(xmin <= s[0] <= xmax and ymin <= s[1] <= ymax for s in path.states)
        # The part ends the path with one straight push along the task's approach heading.
        (ax, ay, _), (gx, gy, _) = path.states[-2], path.states[-1]
        assert math.atan2(gy - ay, gx - ax) == pytest.approx(task.approach_heading_rad, abs=1e-9)
        assert math.degrees(rotation_cost(path.states)) < 360.0


def _with_obstacle(scenario: Scenario, name: str, vertices: list[list[float]]) -> Scenario:
    ws = scenario.workspace
    assert ws is not None
    extra = ObstacleSpec(name=name, vertices_m=tuple((v[0], v[1]) for v in vertices))
    return dataclasses.replace(scenario, workspace=dataclasses.replace(ws, obstacles=(*ws.obstacles, extra)))


def test_goal_in_an_obstacle_is_refused(assembly: Scenario) -> None:
    blocked = _with_obstacle(assembly, "block", [[9.8, 1.3], [9.8, 1.9], [10.4, 1.9], [10.4, 1.3]])
    with pytest.raises(PathPlanningError, match=r"the goal pose \(10\.100, 1\.600, 0\.0°\) puts the part"):
        plan_path(blocked, 0)


def test_goal_outside_the_workspace_is_refused(assembly: Scenario) -> None:
    task = assembly.task
    assert task is not None
    with pytest.raises(PathPlanningError, match=r"the goal \(13\.000, 1\.600\) is outside the workspace"):
        plan_path(assembly, 0, goal=(13.0, 1.6, 0.0))


def test_a_closed_doorway_ends_with_no_path(assembly: Scenario) -> None:
    closed = _with_obstacle(assembly, "door", [[5.5, 2.5], [5.5, 5.5], [5.8, 5.5], [5.8, 2.5]])
    quick = dataclasses.replace(closed, planning=dataclasses.replace(closed.planning, attempts=1))
    # The planner gives up after 0.5 s worth of motion checks on the reference host: a count, not a time.
    with pytest.raises(PathPlanningError, match=r"found no collision-free path in 1000 motion checks \(0\.5 s"):
        plan_path(quick, 0, time_limit_s=0.5)


def test_no_ompl_object_outlives_the_call() -> None:
    # nanobind reports instances still alive at interpreter exit on stderr ("leaked …").
    code = (
        "from tandem.config.scenario_file import load_scenario; from planner.path_planning import plan_path; "
        f"plan_path(load_scenario({str(ASSEMBLY)!r}), 0)"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120, check=False
    )
    assert done.returncode == 0, done.stderr
    assert "leak" not in done.stderr.lower()
    assert done.stderr.strip() == ""


def test_smoothing_prefers_two_pushes_to_a_turn(assembly: Scenario) -> None:
    # Open floor: start and goal differ by a diagonal offset; turning the part costs more than a dog-leg.
    assert assembly.workspace is not None
    open_floor = dataclasses.replace(assembly, workspace=dataclasses.replace(assembly.workspace, obstacles=()))
    path = plan_path(open_floor, 0, start=(2.0, 2.0, 0.0), goal=(4.0, 3.0, 0.0))
    assert rotation_cost(path.states) == pytest.approx(0.0, abs=1e-9)
    for a, b in zip(path.states, path.states[1:], strict=False):
        dx, dy = b[0] - a[0], b[1] - a[1]
        assert min(abs(dx), abs(dy)) < 1e-9  # every edge along a body axis of the unrotated part
    assert np.isclose(path.length_m(), 3.0)


def test_a_part_with_three_directions_travels_every_leg_along_one_of_them() -> None:
    """The triangle translates along x+, y+ and its hypotenuse's normal (225°), not along four body axes."""
    tri = load_scenario(SHIPPED_DIR / "triangle_synth.toml")
    axes = translation_axes(tri)
    assert axes == pytest.approx((0.0, 0.5 * math.pi, math.radians(225.0)))
    assert translation_axes(load_scenario(ASSEMBLY)) == BODY_AXES
    # One tight plan (no attempts with room for corrections around the part): what the test is about is the
    # legs' directions, and the triangle's roomy attempts take a minute to fail through the doorway.
    quick = dataclasses.replace(tri, planning=dataclasses.replace(tri.planning, attempts=1, correction_room=False))
    path = plan_path(quick, seed=0)
    assert path.axes == axes
    translations = [leg for leg in path.legs() if leg.kind == "translate"]
    assert translations
    for leg in translations:
        heading = math.atan2(leg.end[1] - leg.start[1], leg.end[0] - leg.start[0])
        # The leg's direction, seen in the body frame, is one of the part's directions.
        body = heading - leg.start[2]
        assert min(abs(math.remainder(body - a, 2 * math.pi)) for a in axes) < 1e-9
