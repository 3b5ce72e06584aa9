"""How well the robots follow their schedules on a simulated cell: the figure a calibration must improve.

Both robots run one primitive's schedules (planned from the tracker's view, as in a trial) in the simulated
cell of the seed, its `[sim_cell]` errors included, with the part out of the way, so what is measured is the
following alone: the distance of each true axle centre from its reference at every control tick, in world
time. The scenario's `[calibration]` is what the control knows of the cell; the cell's errors are the same
with and without it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from executor.sequencer import plan_primitive
from executor.trajectory import reference_values
from geometry.units import NS
from messages.scenario import Scenario
from planner.primitives import scenario_primitive
from sim_backend.cell_errors import CellErrors, cell_generator, run_generators
from sim_backend.tracker import cell_tracker
from sim_backend.world import SimWorld
from tandem.lockstep.simulation import Lockstep, parking_poses

AWAY_M = 1000.0
"""Where the part waits while the robots run (it would otherwise be pushed) [m]."""


@dataclass(frozen=True)
class TrackingError:
    """Following errors of one run.

    Attributes:
        rms_m: per robot, RMS distance of the axle centre from its reference over the schedule [m].
        max_m: per robot, the largest [m].
    """

    rms_m: tuple[float, float]
    max_m: tuple[float, float]


def tracking_error(scenario: Scenario, seed: int, primitive: str = "x+", distance_m: float = 0.5) -> TrackingError:
    """Run `primitive`'s schedules on the simulated cell of `seed` and measure how closely they are followed."""
    part, prim = scenario_primitive(scenario, primitive)
    world_rng, tracker_rng, park_rng, delay_rng = run_generators([seed, 0, 17])
    errors = CellErrors.draw(scenario, cell_generator(seed))
    robots = parking_poses(scenario, part, prim, park_rng)
    world = SimWorld(scenario, part, world_rng, (AWAY_M, AWAY_M, 0.0), robots, cell_errors=errors)
    loop = Lockstep(scenario, world, *cell_tracker(scenario, errors, tracker_rng, delay_rng))
    loop.run_for(scenario.control.sense_window_s + 0.2)
    t = world.t_ns
    seen = [loop.estimator.estimate(r, t) for r in scenario.robot_ids]
    if seen[0] is None or seen[1] is None:
        msg = "the tracker saw no pose of a robot before the schedules"
        raise RuntimeError(msg)
    poses = tuple((e.x_m, e.y_m, e.theta_rad) for e in seen if e is not None)
    # Planned for the part where the robots can reach it, then run without it: the references are the same.
    plan = plan_primitive(scenario, part, prim, distance_m, (0.0, 0.0, 0.0), (poses[0], poses[1]), t)
    end = plan.schedules[0].t0_ns + round(max(s.duration_s for s in plan.schedules) * NS)
    sq: list[list[float]] = [[], []]
    while world.t_ns < end:
        loop.tick(plan.schedules)
        now = world.t_ns
        for j, (r, s) in enumerate(zip(world.robots, plan.schedules, strict=True)):
            ref = reference_values(s, now)
            sq[j].append((r.x_m - ref[0]) ** 2 + (r.y_m - ref[1]) ** 2)
    rms = tuple(float(math.sqrt(np.mean(e))) for e in sq)
    peak = tuple(float(math.sqrt(max(e))) for e in sq)
    return TrackingError((rms[0], rms[1]), (peak[0], peak[1]))
