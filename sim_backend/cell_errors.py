"""A simulated cell's hardware errors, drawn per run: what `tandem calibrate` and `tandem check` must find.

A real cell on its first day has wheels that run a few per cent off their commands, an effective wheel base
that is not the data sheet's, tracker markers glued a few centimetres off the axle centre and the part's
drawing frame, a tracker that delivers late and unevenly, and daemon hosts whose clocks disagree. The
scenario's `[sim_cell]` table bounds each; `CellErrors.draw` takes the cell's values from their own generator
(`cell_generator`: one cell per seed, shared by its runs and its calibration), so a run's other draws (friction,
supports, tracker noise, parking) are the same with and without them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from messages.keys import PART_BODY
from messages.scenario import Scenario, SimCellSpec

Pose = tuple[float, float, float]
IDENTITY: Pose = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class BaseErrors:
    """One base's truth.

    Attributes:
        left_scale, right_scale: actual wheel speed per commanded [1].
        wheel_base_m: effective wheel base [m].
        marker: the tracker marker's pose in the base frame (x forward [m], y left [m], θ [rad]).
        clock_offset_s: its daemon host's clock less the tracker's [s].
    """

    left_scale: float
    right_scale: float
    wheel_base_m: float
    marker: Pose
    clock_offset_s: float


@dataclass(frozen=True)
class CellErrors:
    """One run's truth of every error `[sim_cell]` bounds.

    Attributes:
        bases: per robot, in the scenario's robot order.
        part_marker: the part's marker pose in its drawing frame.
        latency_s: the tracker's delivery delay this run (its `latency_s` plus the drawn share) [s].
        jitter_s: each frame's further delay is uniform in [0, this] [s].
    """

    bases: tuple[BaseErrors, BaseErrors]
    part_marker: Pose
    latency_s: float
    jitter_s: float

    @classmethod
    def nominal(cls, scenario: Scenario) -> CellErrors:
        """No errors: the cell the scenario describes."""
        b = BaseErrors(1.0, 1.0, scenario.base.wheel_base_m, IDENTITY, 0.0)
        return cls((b, b), IDENTITY, scenario.tracker.latency_s, 0.0)

    @classmethod
    def draw(cls, scenario: Scenario, rng: np.random.Generator) -> CellErrors:
        """This run's errors, uniform within the `[sim_cell]` bounds (the nominal cell where they are 0)."""
        spec: SimCellSpec = scenario.sim_cell
        if spec == SimCellSpec():
            return cls.nominal(scenario)
        bases = []
        for _ in range(2):
            left, right, base, clock = (float(u) for u in rng.uniform(-1.0, 1.0, 4))
            bases.append(
                BaseErrors(
                    left_scale=1.0 + spec.wheel_scale_max * left,
                    right_scale=1.0 + spec.wheel_scale_max * right,
                    wheel_base_m=scenario.base.wheel_base_m * (1.0 + spec.wheel_base_error_max * base),
                    marker=_marker(rng, spec.marker_offset_max_m, spec.marker_heading_max_rad),
                    clock_offset_s=spec.clock_offset_max_s * clock,
                )
            )
        part = _marker(rng, spec.part_marker_offset_max_m, spec.part_marker_heading_max_rad)
        latency = scenario.tracker.latency_s + spec.latency_max_s * float(rng.random())
        return cls((bases[0], bases[1]), part, latency, spec.jitter_s)

    def markers(self, scenario: Scenario) -> dict[str, Pose]:
        """Each tracked body's marker pose in its own frame, by body name (the identity ones left out)."""
        out = {PART_BODY: self.part_marker}
        out.update(zip(scenario.robot_ids, (b.marker for b in self.bases), strict=True))
        return {name: m for name, m in out.items() if m != IDENTITY}

    def to_json(self, scenario: Scenario) -> dict[str, object]:
        """The truth, for a calibration's report and its tests (angles in degrees, times in ms)."""
        return {
            "bases": {
                rid: {
                    "left_scale": b.left_scale,
                    "right_scale": b.right_scale,
                    "wheel_base_m": b.wheel_base_m,
                    "marker": [b.marker[0], b.marker[1], math.degrees(b.marker[2])],
                    "clock_offset_ms": 1e3 * b.clock_offset_s,
                }
                for rid, b in zip(scenario.robot_ids, self.bases, strict=True)
            },
            "part_marker": [self.part_marker[0], self.part_marker[1], math.degrees(self.part_marker[2])],
            "latency_ms": 1e3 * self.latency_s,
            "jitter_ms": 1e3 * self.jitter_s,
        }


def _marker(rng: np.random.Generator, offset_max_m: float, heading_max_rad: float) -> Pose:
    u_r, u_a, u_h = (float(u) for u in rng.random(3))
    r = offset_max_m * math.sqrt(u_r)
    a = 2.0 * math.pi * u_a
    return (r * math.cos(a), r * math.sin(a), heading_max_rad * (2.0 * u_h - 1.0))


def marker_pose(body: Pose, marker: Pose) -> Pose:
    """Where the tracker sees a marker mounted at `marker` (body frame) on a body at `body` (world)."""
    x, y, th = body
    mx, my, mth = marker
    c, s = math.cos(th), math.sin(th)
    return (x + c * mx - s * my, y + s * mx + c * my, th + mth)


CELL_SALT = 11
"""Mixed into a seed for the cell's errors (a run's own draws use other entropy)."""


def cell_generator(seed: int) -> np.random.Generator:
    """The generator of the simulated cell's errors under `seed`: one cell per seed, the same for every run of it
    and for its calibration (a real cell's wheels and markers do not change from run to run)."""
    return np.random.default_rng(np.random.SeedSequence([seed, CELL_SALT]))


def run_generators(
    entropy: Sequence[int],
) -> tuple[np.random.Generator, np.random.Generator, np.random.Generator, np.random.Generator]:
    """A run's generators: world, tracker, parking, frame delays (in that order; the first three are the ones runs
    drew before `[sim_cell]` existed, so its all-zero default changes no run)."""
    g = [np.random.default_rng(s) for s in np.random.SeedSequence(list(entropy)).spawn(4)]
    return g[0], g[1], g[2], g[3]
