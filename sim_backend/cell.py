"""One run's simulated cell: the world, its tracker and when the tracker's frames arrive, on the cell of a seed.

Every simulated run builds these the same way: the cell's errors are those of its seed (`cell_generator`, one
cell per seed, whatever the run), the world's bases and the tracker's markers take them, and the run's own
generators (`run_generators`) seed the world, the tracker's noise and the frame delays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from geometry.part import PartGeometry
from messages.scenario import Scenario
from sim_backend.cell_errors import CellErrors, Pose, cell_generator
from sim_backend.tracker import FrameDelay, SimTracker
from sim_backend.world import SimWorld

AWAY_M = 1000.0
"""Where a body that takes no part in a drive waits, out of every other's reach [m]."""


@dataclass(frozen=True)
class SimulatedCell:
    """A run's simulated cell.

    Attributes:
        world: bases and part, with the cell's wheel errors.
        tracker: noisy poses of the cell's markers.
        delay: when each frame reaches the processes.
        errors: the cell's errors (the truth a calibration must find).
    """

    world: SimWorld
    tracker: SimTracker
    delay: FrameDelay
    errors: CellErrors


def simulated_cell(
    scenario: Scenario,
    part: PartGeometry,
    seed: int,
    generators: tuple[np.random.Generator, np.random.Generator, np.random.Generator, np.random.Generator],
    part_pose: Pose,
    robot_poses: tuple[Pose, Pose],
) -> SimulatedCell:
    """The cell of `seed` with a run's bodies placed (`generators`: the run's `run_generators`; its parking one is
    the caller's, for `robot_poses`)."""
    world_rng, tracker_rng, _, delay_rng = generators
    errors = CellErrors.draw(scenario, cell_generator(seed))
    world = SimWorld(scenario, part, world_rng, part_pose, robot_poses, cell_errors=errors)
    tracker = SimTracker(scenario.tracker, scenario.errors, scenario.bodies, tracker_rng, errors.markers(scenario))
    return SimulatedCell(world, tracker, FrameDelay(errors.latency_s, errors.jitter_s, delay_rng), errors)
