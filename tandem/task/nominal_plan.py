"""The nominal primitive plan of a task: the tracker run on predictions instead of sensed poses.

From the start pose (robots parked as in a run), the tracker chooses a primitive, the sequencer plans both
robots' schedules for it (so a plan whose transitions do not fit fails here as it would on the robots), and
the part is assumed to end at the centre of the primitive's reachable-set box, the robots at the ends of their
schedules. Execution re-plans after every sense; this list is what the plan would be if every push came out
at the centre of its bounds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from executor.errors import PlanningError
from executor.sequencer import PrimitivePlan
from executor.trajectory import reference
from geometry.part import PartGeometry
from geometry.se2 import Pose, compose
from messages.scenario import Scenario
from planner.tracking import Action, Done, PathTracker, Stuck
from planner.workspace import WorkspaceChecker
from tandem.task.loop import primitive_feasibility
from tandem.task.model import TaskModel, park_robots


@dataclass(frozen=True)
class NominalStep:
    """One primitive of the nominal plan: the tracker's action and where it predicts the part ends."""

    action: Action
    predicted: Pose

    def to_json(self) -> dict[str, Any]:
        """`{"primitive", "distance", "mode", "start": [x, y, θ°], "predicted": [...], "bounds": {...}}`."""
        a = self.action
        return {
            "primitive": a.primitive,
            "distance": a.distance_m,
            "mode": a.mode,
            "start": [a.start[0], a.start[1], math.degrees(a.start[2])],
            "predicted": [self.predicted[0], self.predicted[1], math.degrees(self.predicted[2])],
            "bounds": a.box.to_json(),
        }


@dataclass(frozen=True)
class NominalPlan:
    """The steps and how the dry run ended (`goal`, `stuck: …` or `primitive_limit`)."""

    steps: tuple[NominalStep, ...]
    outcome: str


def nominal_plan(scenario: Scenario, model: TaskModel, seed: int) -> NominalPlan:
    """Dry-run the tracker along the model's path with predicted outcomes (deterministic in `seed`)."""
    if scenario.task is None or scenario.workspace is None:
        msg = f"scenario {scenario.name!r} has no task or workspace"
        raise PlanningError(msg)
    part = PartGeometry.from_spec(scenario.part)
    checker = WorkspaceChecker(scenario.workspace)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0, 7]).spawn(3)[2])
    pose: Pose = scenario.task.start
    robots = park_robots(scenario, part, pose, checker, rng)
    tracker = PathTracker(scenario, part, model.path, checker, model.envelopes)
    steps: list[NominalStep] = []
    for _ in range(scenario.tracking.max_primitives):
        plans: dict[int, PrimitivePlan] = {}
        feasible = primitive_feasibility(scenario, part, checker, robots, 0, plans)
        decision = tracker.decide(pose, feasible)
        if isinstance(decision, Done):
            return NominalPlan(tuple(steps), "goal")
        if isinstance(decision, Stuck):
            return NominalPlan(tuple(steps), f"stuck: {decision.reason}")
        box = decision.box
        centre = box.centre()
        predicted = compose(pose, centre)
        steps.append(NominalStep(decision, predicted))
        ends = []
        for sched in plans[id(decision)].schedules:
            last = sched.segments[-1]
            ref = reference(sched, sched.t0_ns + round((last.start_s + last.duration_s + 1.0) * 1e9))
            ends.append((ref.x_m, ref.y_m, ref.facing_rad))
        robots = (ends[0], ends[1])
        pose = predicted
    return NominalPlan(tuple(steps), "primitive_limit")
