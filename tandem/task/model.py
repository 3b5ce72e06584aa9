"""What every run of a task shares (the planned path, the rotation envelopes) and where its robots start."""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from executor.errors import PlanningError
from executor.limits import transition_radius_m
from geometry.part import PartGeometry
from messages.scenario import Scenario
from planner.path_planning import PartPath, plan_path
from planner.primitives import scenario_primitive
from planner.rotation_envelope import RotationEnvelope, rotation_envelope
from planner.workspace import WorkspaceChecker


def park_robots(
    scenario: Scenario,
    part: PartGeometry,
    pose: tuple[float, float, float],
    checker: WorkspaceChecker,
    rng: np.random.Generator,
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Two robot poses on the transition circle around the part, clear of obstacles and of each other."""
    r = scenario.robot.radius_m
    radius = transition_radius_m(scenario, part)
    angles = np.linspace(-math.pi, math.pi, 72, endpoint=False)
    centres = np.stack((pose[0] + radius * np.cos(angles), pose[1] + radius * np.sin(angles)), axis=-1)
    free = np.flatnonzero(checker.disks_free(centres, r + 0.05))
    if free.size < 2:
        msg = "no room to park the robots beside the part at its start"
        raise PlanningError(msg)
    first = int(rng.choice(free))
    sep = np.abs(np.angle(np.exp(1j * (angles[free] - angles[first]))))
    second = int(free[np.argmax(sep)])
    out = [(float(centres[k, 0]), float(centres[k, 1]), float(angles[k] + math.pi)) for k in (first, second)]
    return out[0], out[1]


@dataclass(frozen=True)
class TaskModel:
    """What every run of a task shares: the planned path and the rotation primitives' reachable sets.

    Attributes:
        path: the OMPL path (planned once; each run re-decides its primitives from what it senses).
        envelopes: Monte Carlo envelopes of the rotation primitives, by name.
    """

    path: PartPath
    envelopes: dict[str, RotationEnvelope]


def prepare_task(scenario: Scenario, seed: int, progress: Callable[[str, int, int], None] | None = None) -> TaskModel:
    """Plan the path and tabulate the rotation envelopes (deterministic in `seed`).

    Raises:
        PlanningError: the scenario has no translation primitive.
        PathPlanningError: the request is infeasible (see `planner.path_planning.plan_path`).
    """
    if not any(p.kind == "translation" for p in scenario.primitives):
        msg = (
            f"scenario {scenario.name!r} has no translation primitive to push its part with: make them with "
            "`tandem synthesize SCENARIO --out FILE.toml`"
        )
        raise PlanningError(msg)
    path = plan_path(scenario, seed)
    envelopes = {}
    for spec in scenario.primitives:
        _, prim = scenario_primitive(scenario, spec.name)
        if prim.kind != "rotation":
            continue
        hook = None if progress is None else functools.partial(progress, spec.name)
        envelopes[spec.name] = rotation_envelope(scenario, spec.name, scenario.tracking.envelope_samples, seed, hook)
    return TaskModel(path=path, envelopes=envelopes)
