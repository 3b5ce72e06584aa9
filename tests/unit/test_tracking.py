"""The hybrid path tracker: mode choice, push lengths that keep the reachable-set box in the tube, fall-through
when a candidate cannot be executed, and the run-time model check."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from geometry.part import PartGeometry
from geometry.se2 import compose
from messages.scenario import Scenario, TaskSpec, WorkspaceSpec
from planner.bounds import Box
from planner.path_planning import PartPath
from planner.rotation_envelope import RotationEnvelope, rotation_envelope
from planner.tracking import (
    RECOVERY_TUBE,
    Action,
    Done,
    PathTracker,
    Stuck,
    box_corners,
    distance_to_polyline,
    violates,
)
from planner.workspace import WorkspaceChecker
from tandem.config.shipped import SHIPPED_DIR


@pytest.fixture(scope="module")
def tasked(scenario: Scenario) -> Scenario:
    task = TaskSpec(
        start=(0.0, 0.0, 0.0),
        goal=(3.0, 0.0, 0.0),
        E_p_m=0.2,
        goal_tolerance_m=0.08,
        goal_tolerance_rad=math.radians(8.0),
    )
    return dataclasses.replace(
        scenario, task=task, workspace=WorkspaceSpec(bounds_m=(-3.0, -3.0, 6.0, 3.0), obstacles=())
    )


@pytest.fixture(scope="module")
def envelopes(scenario: Scenario) -> dict[str, RotationEnvelope]:
    return {name: rotation_envelope(scenario, name, 40, 0) for name in ("theta+", "theta-")}


def _tracker(
    scenario: Scenario,
    part: PartGeometry,
    states: tuple[tuple[float, float, float], ...],
    envelopes: dict[str, RotationEnvelope] | None = None,
) -> PathTracker:
    assert scenario.workspace is not None
    checker = WorkspaceChecker(scenario.workspace)
    path = PartPath(states=states, planner="test", planning_time_s=0.0)
    return PathTracker(scenario, part, path, checker, envelopes or {})


def _inside_tube(action: Action, polyline: np.ndarray, e_p: float) -> bool:
    corners = np.array([compose(action.start, tuple(c)) for c in box_corners(action.box)])
    return bool(np.max(distance_to_polyline(corners[:, :2], polyline)) <= e_p + 1e-12)


def test_on_the_path_it_advances_as_far_as_the_tube_allows(tasked: Scenario, part: PartGeometry) -> None:
    tracker = _tracker(tasked, part, ((0.0, 0.0, 0.0), (3.0, 0.0, 0.0)))
    action = tracker.decide((0.0, 0.0, 0.0))
    assert isinstance(action, Action)
    assert (action.primitive, action.mode) == ("x+", "advance")
    line = np.array([[0.0, 0.0], [3.0, 0.0]])
    assert _inside_tube(action, line, 0.2)
    # One push step more would leave the tube (or exceed the primitive's travel).
    longer = tracker.admissible((0.0, 0.0, 0.0), "x+", action.distance_m + tasked.tracking.push_step_m)[0]
    prim_max = next(p for p in tasked.primitives if p.name == "x+").distance_m
    assert longer is None or action.distance_m + tasked.tracking.push_step_m > prim_max


def test_a_heading_error_is_corrected_first(
    tasked: Scenario, part: PartGeometry, envelopes: dict[str, RotationEnvelope]
) -> None:
    line = ((0.0, 0.0, 0.0), (3.0, 0.0, 0.0))
    for heading, name in ((-10.0, "theta+"), (10.0, "theta-")):
        action = _tracker(tasked, part, line, envelopes).decide((0.5, 0.0, math.radians(heading)))
        assert isinstance(action, Action)
        assert (action.primitive, action.mode) == (name, "orient")
        # d from the nominal two-disk kinematics: the envelope's orientation range brackets the needed turn.
        assert action.box.theta[0] <= math.radians(-heading) <= action.box.theta[1]
        assert _inside_tube(action, np.array([[0.0, 0.0], [3.0, 0.0]]), 0.2)


def test_a_cross_track_error_is_pushed_back(tasked: Scenario, part: PartGeometry) -> None:
    tracker = _tracker(tasked, part, ((0.0, 0.0, 0.0), (3.0, 0.0, 0.0)))
    above = tracker.decide((0.5, 0.08, 0.0))
    assert isinstance(above, Action)
    assert (above.primitive, above.mode) == ("y-", "lateral")
    assert above.distance_m == pytest.approx(0.08, abs=tasked.tracking.push_step_m)
    below = tracker.decide((0.5, -0.08, 0.0))
    assert isinstance(below, Action)
    assert below.primitive == "y+"


def test_an_infeasible_correction_gives_way_to_the_next_mode(
    tasked: Scenario, part: PartGeometry, envelopes: dict[str, RotationEnvelope]
) -> None:
    tracker = _tracker(tasked, part, ((0.0, 0.0, 0.0), (3.0, 0.0, 0.0)), envelopes)
    refused: list[str] = []

    def no_rotations(action: Action) -> str | None:
        if action.mode == "orient":
            refused.append(action.primitive)
            return "no room to circle the part"
        return None

    action = tracker.decide((0.5, 0.0, math.radians(-7.0)), no_rotations)
    assert refused == ["theta+"]
    assert isinstance(action, Action)
    assert action.mode == "advance"

    def nothing(action: Action) -> str | None:
        return "blocked"

    stuck = tracker.decide((0.5, 0.0, math.radians(-7.0)), nothing)
    assert isinstance(stuck, Stuck)
    assert "orient theta+: blocked" in stuck.reason
    assert "advance x+: blocked" in stuck.reason


def test_an_l_bent_path_switches_primitive_at_the_corner(tasked: Scenario, part: PartGeometry) -> None:
    tracker = _tracker(tasked, part, ((0.0, 0.0, 0.0), (1.5, 0.0, 0.0), (1.5, 1.5, 0.0)))
    first = tracker.decide((0.0, 0.0, 0.0))
    assert isinstance(first, Action)
    assert first.primitive == "x+"
    second = tracker.decide((1.5, 0.0, 0.0))
    assert isinstance(second, Action)
    assert second.primitive == "y+"
    assert second.leg == 1


def test_at_the_goal_it_is_done(tasked: Scenario, part: PartGeometry) -> None:
    tracker = _tracker(tasked, part, ((0.0, 0.0, 0.0), (3.0, 0.0, 0.0)))
    done = tracker.decide((2.99, 0.01, math.radians(1.0)))
    assert isinstance(done, Done)
    assert done.error_m == pytest.approx(math.hypot(0.01, 0.01))


def test_an_obstacle_shortens_the_push(tasked: Scenario, part: PartGeometry) -> None:
    from messages.scenario import ObstacleSpec

    wall = ObstacleSpec("wall", ((1.5, -2.0), (1.5, 2.0), (1.8, 2.0), (1.8, -2.0)))
    walled = dataclasses.replace(tasked, workspace=WorkspaceSpec(bounds_m=(-3.0, -3.0, 6.0, 3.0), obstacles=(wall,)))
    free = _tracker(tasked, part, ((0.0, 0.0, 0.0), (3.0, 0.0, 0.0))).decide((0.0, 0.0, 0.0))
    short = _tracker(walled, part, ((0.0, 0.0, 0.0), (3.0, 0.0, 0.0))).decide((0.0, 0.0, 0.0))
    assert isinstance(free, Action)
    assert isinstance(short, Action)
    assert short.distance_m < free.distance_m
    # The part's leading edge (0.61 m ahead of the COM) stays short of the wall. The robots push from behind:
    # no room for them is kept in front of the part (a part grown by their diameter all round would stop 0.3 m
    # earlier, and a part that fits a bay could not be pushed into it).
    assert short.box.x[1] + 0.6125 <= 1.5 + 1e-9
    assert short.box.x[1] + 0.6125 + 2 * tasked.robot.radius_m > 1.5


def test_a_model_violation_is_an_outcome_outside_the_box_grown_by_the_sensing_error(tasked: Scenario) -> None:
    box = Box(x=(0.4, 0.5), y=(-0.1, 0.1), theta=(-0.05, 0.05))
    action = Action("x+", 0.5, "advance", 0, (1.0, 1.0, math.pi / 2), box)
    e_t = tasked.errors.E_t_m
    assert not violates(action, (1.0, 1.45, math.pi / 2), tasked)  # 0.45 ahead in the start frame
    assert not violates(action, (1.0, 1.5 + 0.9 * e_t, math.pi / 2), tasked)
    assert violates(action, (1.0, 1.5 + 1.1 * e_t + 0.001, math.pi / 2), tasked)
    assert violates(action, (1.0, 1.45, math.pi / 2 + 0.05 + tasked.errors.E_theta_rad + 0.01), tasked)


def _synth_corner(
    start: tuple[float, float, float], lateral_tolerance_m: float | None = None
) -> tuple[Scenario, PartGeometry, dict[str, RotationEnvelope]]:
    """The synthesised L (whose turns drift it) in an open room, tasked from `start` to a quarter turn at
    (1, 1), with its rotations' envelopes."""
    from tandem.config.scenario_file import load_scenario

    synth = load_scenario(SHIPPED_DIR / "l_shape_synth.toml")
    task = TaskSpec(
        start=start, goal=(1.0, 1.0, math.pi / 2), E_p_m=0.2, goal_tolerance_m=0.08, goal_tolerance_rad=0.14
    )
    tracking = synth.tracking
    if lateral_tolerance_m is not None:
        tracking = dataclasses.replace(tracking, lateral_tolerance_m=lateral_tolerance_m)
    synth = dataclasses.replace(
        synth, task=task, tracking=tracking, workspace=WorkspaceSpec(bounds_m=(-3, -3, 6, 6), obstacles=())
    )
    envelopes = {name: rotation_envelope(synth, name, 40, 0) for name in ("theta+", "theta-")}
    return synth, PartGeometry.from_spec(synth.part), envelopes


def test_a_turn_whose_box_leaves_the_tube_is_preceded_by_a_push_that_recentres_the_part() -> None:
    # The synthesised θ+ turns about a point off the COM: from 0.15 m beside the corner its box leaves the tube.
    synth, part, envelopes = _synth_corner((1.0, 0.0, 0.0))
    corner = ((1.0, 0.0, 0.0), (1.0, 0.0, math.pi / 2), (1.0, 1.0, math.pi / 2))
    sensed = (1.12, -0.09, 0.0)
    first = _tracker(synth, part, corner, envelopes).decide(sensed)
    assert isinstance(first, Action)
    assert (first.mode, first.primitive) == ("recentre", "x-")
    polyline = np.array([s[:2] for s in corner])
    assert _inside_tube(first, polyline, 0.2)
    # Where that push lands the part (its box's centre), the turn fits.
    b = first.box
    after = compose(sensed, (0.5 * (b.x[0] + b.x[1]), 0.5 * (b.y[0] + b.y[1]), 0.5 * (b.theta[0] + b.theta[1])))
    second = _tracker(synth, part, corner, envelopes).decide(after)
    assert isinstance(second, Action)
    assert (second.mode, second.primitive) == ("orient", "theta+")
    assert _inside_tube(second, polyline, 0.2)


def test_a_leg_before_a_turn_ends_where_the_turn_must_start_so_no_push_back_is_needed() -> None:
    # The synthesised θ+ drifts the part; the x+ leg that leads to its corner stops short by that drift. A
    # lateral (and leg-finishing) tolerance of 2 cm, like the assembly layout's 3 cm: the drift must exceed it.
    synth, part, envelopes = _synth_corner((0.0, 0.0, 0.0), lateral_tolerance_m=0.02)
    tracking = synth.tracking
    states = ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (1.0, 0.0, math.pi / 2), (1.0, 1.0, math.pi / 2))
    tracker = _tracker(synth, part, states, envelopes)
    assert synth.task is not None
    goal_tol = synth.task.goal_tolerance_rad * tracking.stop_fraction
    start = tracker._next_turn_start((0.0, 0.0, 0.0), goal_tol)
    assert start is not None
    turn_box = tracker._box("theta+", round(tracker._rotation_for(math.pi / 2)[1], 3))
    assert turn_box is not None
    # The turn's box centre, from the turn's start, lands on the corner.
    centre_x, centre_y = 0.5 * (turn_box.x[0] + turn_box.x[1]), 0.5 * (turn_box.y[0] + turn_box.y[1])
    assert start == pytest.approx((1.0 - centre_x, -centre_y), abs=1e-9)
    assert abs(1.0 - start[0]) > 2 * tracking.lateral_tolerance_m  # the drift this test is about
    first = tracker.decide((0.0, 0.0, 0.0))
    assert isinstance(first, Action)
    assert (first.mode, first.primitive) == ("advance", "x+")
    assert first.distance_m <= start[0] + 1e-9
    # Arrived there (within the lateral tolerance), the leg is done: the next action is the turn, not a push back.
    arrived = (start[0], 0.0, 0.0)
    turn = tracker.decide(arrived)
    assert isinstance(turn, Action)
    assert (turn.mode, turn.primitive) == ("orient", "theta+")


def test_a_turn_that_would_land_short_along_the_next_leg_is_taken_without_a_push_back() -> None:
    synth, part, envelopes = _synth_corner((1.0, 0.0, 0.0))
    corner = ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (1.0, 0.0, math.pi / 2), (1.0, 1.0, math.pi / 2))
    tracker = _tracker(synth, part, corner, envelopes)
    tracker.leg = 1  # at the corner's turn
    start = tracker._turn_start((0.0, 0.0, 0.0), math.pi / 2, corner[1])
    assert start is not None
    # 0.11 m behind where the turn must start, along the next leg (+y): more than E_p / 2 off, all of it along.
    sensed = (start[0], start[1] - 0.11, 0.0)
    assert tracker._landing_miss(sensed, start) == pytest.approx(0.0, abs=1e-12)
    across = (start[0] + 0.11, start[1], 0.0)
    assert tracker._landing_miss(across, start) == pytest.approx(0.11, abs=1e-12)
    action = tracker.decide(sensed)
    assert isinstance(action, Action)
    assert (action.mode, action.primitive) == ("orient", "theta+")
    # 0.11 m across it a push back is tried first; the synthesised pivot's turn starts 0.14 m beside the leg
    # (its COM moves that far as it turns), where no push back fits the tube: the turn is taken instead.
    pushed_back = _tracker(synth, part, corner, envelopes)
    pushed_back.leg = 1
    reasons: list[str] = []
    assert pushed_back._recentre_to(across, start, reasons) is None
    assert "box leaves the E_p tube" in reasons[0]
    first = pushed_back.decide(across)
    assert isinstance(first, Action)
    assert (first.mode, first.primitive) == ("orient", "theta+")


def test_when_no_box_fits_the_tube_one_decision_is_made_in_the_wider_recovery_tube(
    tasked: Scenario, part: PartGeometry
) -> None:
    line = ((0.0, 0.0, 0.0), (3.0, 0.0, 0.0))
    probe = _tracker(tasked, part, line)
    d_min = tasked.tracking.min_push_m
    box = probe.admissible((0.5, 0.0, 0.0), "x+", d_min)[0]
    assert box is not None
    # The shortest x+ leaves a tube a tenth narrower than its box's half-width, but fits the recovery tube.
    half = max(abs(box.y[0]), abs(box.y[1]))
    task = tasked.task
    assert task is not None
    narrow = dataclasses.replace(tasked, task=dataclasses.replace(task, E_p_m=0.9 * half))
    tracker = _tracker(narrow, part, line)
    action = tracker.decide((0.5, 0.0, 0.0))
    assert isinstance(action, Action), action
    assert action.tube_m == pytest.approx(RECOVERY_TUBE * 0.9 * half)
    assert _inside_tube(action, np.array(line)[:, :2], action.tube_m)
    assert not _inside_tube(action, np.array(line)[:, :2], 0.9 * half)
    # Afterwards the tube is E_p again: a decision that fits it says so.
    assert tracker._tube_m() == pytest.approx(0.9 * half)
    # Too narrow even for the recovery tube: stuck, and the reason names both tubes.
    hopeless = dataclasses.replace(tasked, task=dataclasses.replace(task, E_p_m=0.5 * half))
    stuck = _tracker(hopeless, part, line).decide((0.5, 0.0, 0.0))
    assert isinstance(stuck, Stuck)
    assert "E_p tube" in stuck.reason
    assert f"in the {RECOVERY_TUBE:g}x tube" in stuck.reason
