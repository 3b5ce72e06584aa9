"""A world's contact step in one compiled call (`compiled_step`) is the composed kernels' step, bit for bit."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from geometry.part import PartGeometry
from messages.scenario import Scenario
from sim_backend import world as world_module
from sim_backend.mechanics import stepper
from sim_backend.mechanics.contact_types import mode_group
from sim_backend.mechanics.stepper import ContactState
from sim_backend.world import SimWorld


def _fields(state: ContactState) -> list[tuple[str, bytes, str, tuple[int, ...]]]:
    arrays: dict[str, Any] = {
        **{f"geometry.{k}": v for k, v in vars(state.geometry).items()},
        **{f"solutions.{k}": v for k, v in vars(state.solutions).items()},
        "chosen": state.chosen,
        "twist": state.twist,
    }
    out = [(k, np.ascontiguousarray(v).tobytes(), str(v.dtype), v.shape) for k, v in sorted(arrays.items())]
    return [*out, ("complete", bytes([state.complete]), "bool", ())]


def _recorded_steps(
    scenario: Scenario, part: PartGeometry, seed: int, monkeypatch: pytest.MonkeyPatch
) -> list[tuple[Any, ...]]:
    """The arguments of every persistent solve of a world pushed about by random wheel commands."""
    calls: list[tuple[Any, ...]] = []
    solve = stepper.solve_state_persistent

    def record(*args: Any, **kwargs: Any) -> ContactState:
        calls.append((args, kwargs))
        return solve(*args, **kwargs)

    monkeypatch.setattr(world_module, "solve_state_persistent", record)
    rng = np.random.default_rng(seed)
    gap = part.circumradius_m + scenario.robot.radius_m
    robots = [(gap * math.cos(a), gap * math.sin(a), a + math.pi) for a in rng.uniform(-math.pi, math.pi, 2)]
    w = SimWorld(scenario, part, np.random.default_rng(seed + 100), (0.0, 0.0, 0.2), (robots[0], robots[1]))
    for k in range(300):
        for j in range(2):
            left, right = (float(v) for v in rng.normal(0.15, 0.25, 2))
            w.command(j, left, right)
        dt = 0.04 if k % 10 else float(rng.uniform(0.005, 0.05))
        w.solve(dt)
        for _ in range(4):
            w.advance(dt / 4)
    monkeypatch.undo()
    return calls


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_single_call_step_is_the_composed_step(
    scenario: Scenario, part: PartGeometry, seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls = _recorded_steps(scenario, part, seed, monkeypatch)
    # The same kernels under another name: solve_state_persistent composes them (geometry, problem, solver,
    # closest) instead of taking its single-call path, which is only the product's (`stepper.COMPILED`).
    c = stepper.COMPILED
    composed = stepper.Mechanics("composed", c.solve, c.geometry, c.problem)
    complete = contact = switched = 0
    for args, kwargs in calls:
        got = stepper.solve_state_persistent(*args, **kwargs)
        alt = list(args)
        alt[4] = dataclasses.replace(args[4], implementation=composed)
        want = stepper.solve_state_persistent(*alt, **kwargs)
        assert _fields(got) == _fields(want)
        contact += bool(np.any(got.geometry.gap < scenario.mechanics.contact_gap_m))
        complete += got.complete
        previous = args[5]
        if previous is not None and previous.modes is not None and got.modes is not None:
            switched += mode_group(got.modes) != mode_group(previous.modes)
    # The walk must exercise every path: steps at rest and in contact, mode-group switches along the cascade
    # (seen: 9-12 a walk) and, on seed 1, a jam where no group has a solution (106 full enumerations).
    assert contact > 150, contact
    assert len(calls) - contact > 20
    assert switched >= 5, switched
    if seed == 1:
        assert complete > 50, complete
