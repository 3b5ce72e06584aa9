"""Schedules are checked on arrival: every schedule the sequencer plans passes, and a malformed one names its
segment and field."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from executor.schedule_check import schedule_problems
from executor.sequencer import plan_primitive
from geometry.units import NS
from messages.control import Schedule, SegmentKind
from messages.scenario import Scenario
from planner.primitives import scenario_primitive
from tandem.lockstep.simulation import parking_poses

PRIMS = ["x+", "y+", "x-", "y-", "theta+", "theta-"]


def _planned(scenario: Scenario, name: str, seed: int) -> tuple[Schedule, Schedule]:
    part, prim = scenario_primitive(scenario, name)
    robots = parking_poses(scenario, part, prim, np.random.default_rng(seed))
    plan = plan_primitive(scenario, part, prim, prim.distance_m, (0.0, 0.0, 0.0), robots, 5 * NS)
    return plan.schedules[0], plan.schedules[1]


@pytest.mark.parametrize("name", PRIMS)
def test_every_planned_schedule_passes(scenario: Scenario, name: str) -> None:
    limit = scenario.base.wheel_speed_max_m_s
    for seed in range(5):
        for schedule in _planned(scenario, name, seed):
            assert schedule.segments
            assert schedule_problems(schedule, limit) == []


def _with_segment(schedule: Schedule, k: int, **changes: object) -> Schedule:
    segments = list(schedule.segments)
    segments[k] = dataclasses.replace(segments[k], **changes)  # type: ignore[arg-type]
    return dataclasses.replace(schedule, segments=tuple(segments))


def test_malformed_schedules_name_the_segment_and_field(scenario: Scenario) -> None:
    schedule, _ = _planned(scenario, "theta+", 0)
    limit = scenario.base.wheel_speed_max_m_s
    cases = {
        "radius_m 0.0: an arc needs a radius": _with_segment(schedule, 0, kind=SegmentKind.ARC, radius_m=0.0),
        "heading_rad is nan": _with_segment(schedule, 0, heading_rad=math.nan),
        "absurd": _with_segment(schedule, 0, heading_rad=1e300),
        "duration_s -1.0: expected ≥ 0": _with_segment(schedule, 0, duration_s=-1.0),
        "speed_m_s 9.0: expected within [0, 0.5]": _with_segment(schedule, 0, speed_m_s=9.0),
        "turn 0: expected +1 or −1": _with_segment(schedule, 0, turn=0),
        "is outside any cell": _with_segment(schedule, 0, x_m=1e9),
    }
    for phrase, bad in cases.items():
        problems = schedule_problems(bad, limit)
        assert problems, phrase
        assert phrase in problems[0], problems
        assert problems[0].startswith("segment "), problems
    assert schedule_problems(dataclasses.replace(schedule, segments=()), limit) == ["no segments"]
