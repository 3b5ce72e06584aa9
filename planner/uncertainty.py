"""The uncertainty set of §III-C and how the robustness check samples it (docs/physics.md §3.2).

Every draw comes from one seeded `numpy.random.Generator`, in a fixed order (supports, μ_c, sensing
orientation, sensing position, robot velocity errors), so a seed reproduces a sample set exactly. Scalar
quantities are drawn on the boundary of their set with probability `boundary_fraction`: Φ's violations are
monotone in them, so the boundary is where failures live.

μ_s is not sampled: the kinematics do not depend on it (the quasi-static system is homogeneous in (λ, μ_s),
docs/physics.md §2.1), and the force checks are evaluated at the ends of its range instead, which is the exact
worst case rather than a sample of it.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from geometry.linalg import F64
from geometry.part import PartGeometry
from messages.scenario import ErrorSpec, Scenario
from sim_backend.mechanics.supports import random_support_sets, vertex_support_sets


@dataclass(frozen=True)
class VelocityErrors:
    """Pre-drawn piecewise-constant robot velocity errors.

    Attributes:
        switch_s: `(N, 2, K)` start time of each segment [s]; segment 0 starts at 0.
        vectors: `(N, 2, K, 2)` error velocity of each segment [m/s; planned frame], |e| ≤ E_v.
    """

    switch_s: F64
    vectors: F64

    def take(self, index: NDArray[np.intp]) -> VelocityErrors:
        """The samples at `index`."""
        return VelocityErrors(self.switch_s[index], self.vectors[index])


@dataclass(frozen=True)
class UncertaintySamples:
    """N draws from the uncertainty set.

    Attributes:
        supports_body: `(N, 3, 2)` support points [m; body frame].
        mu_c: `(N,)` robot–part friction coefficients.
        offsets: `(N, 3)` true part pose in the planned (sensed) frame: (δx [m], δy [m], δθ [rad]).
        velocity: robot velocity errors.
        vertex_set: `(N,)` the supports are a deterministic vertex triple.
    """

    supports_body: F64
    mu_c: F64
    offsets: F64
    velocity: VelocityErrors
    vertex_set: NDArray[np.bool_]

    @property
    def count(self) -> int:
        """Number of samples N."""
        return int(self.mu_c.shape[0])

    def take(self, index: NDArray[np.intp]) -> UncertaintySamples:
        """The samples at `index`."""
        return UncertaintySamples(
            self.supports_body[index],
            self.mu_c[index],
            self.offsets[index],
            self.velocity.take(index),
            self.vertex_set[index],
        )


def _biased_interval(rng: np.random.Generator, lo: float, hi: float, n: int, fraction: float) -> F64:
    on_edge = rng.random(n) < fraction
    pick_hi = rng.random(n) < 0.5
    inner = rng.uniform(lo, hi, n)
    return np.where(on_edge, np.where(pick_hi, hi, lo), inner)


def _biased_disk(rng: np.random.Generator, radius: float, shape: tuple[int, ...], fraction: float) -> F64:
    on_edge = rng.random(shape) < fraction
    r = np.where(on_edge, radius, radius * np.sqrt(rng.random(shape)))
    angle = rng.uniform(-math.pi, math.pi, shape)
    return np.stack((r * np.cos(angle), r * np.sin(angle)), axis=-1)


def draw_uncertainty(
    scenario: Scenario, part: PartGeometry, n: int, duration_s: float, rng: np.random.Generator
) -> UncertaintySamples:
    """N samples of supports, μ_c, sensing offsets and velocity errors (docs/physics.md §3.2).

    The first samples carry the deterministic vertex support sets (when the scenario asks for them), the rest
    random support triangles; every other quantity is random for all samples.
    """
    sp, fr, er, sa = scenario.supports, scenario.friction, scenario.errors, scenario.sampling
    extremes = vertex_support_sets(part, sp.min_barycentric) if sp.include_vertex_sets else np.zeros((0, 3, 2))
    extremes = extremes[:n]
    randoms = random_support_sets(part, n - len(extremes), sp.min_barycentric, rng)
    supports = np.concatenate((extremes, randoms), axis=0)
    vertex_set = np.arange(n) < len(extremes)
    mu_c = _biased_interval(rng, fr.mu_c_range[0], fr.mu_c_range[1], n, sa.boundary_fraction)
    dtheta = _biased_interval(rng, -er.E_theta_rad, er.E_theta_rad, n, sa.boundary_fraction)
    dp = _biased_disk(rng, er.E_t_m, (n,), sa.boundary_fraction)
    offsets = np.concatenate((dp, dtheta[:, None]), axis=1)
    segments = math.ceil(3.0 * duration_s / sa.dwell_mean_s) + 8
    dwell = rng.exponential(sa.dwell_mean_s, (n, 2, segments))
    switch = np.concatenate((np.zeros((n, 2, 1)), np.cumsum(dwell, axis=-1)[..., :-1]), axis=-1)
    vectors = _biased_disk(rng, er.E_v_m_s, (n, 2, segments), sa.boundary_fraction)
    return UncertaintySamples(
        supports_body=supports,
        mu_c=mu_c,
        offsets=offsets,
        velocity=VelocityErrors(switch_s=switch, vectors=vectors),
        vertex_set=vertex_set,
    )


def nominal_uncertainty(scenario: Scenario, part: PartGeometry) -> UncertaintySamples:
    """One sample with the nominal supports and μ_c and no sensing or actuation error."""
    com = np.array(scenario.part.com_m)
    supports = (np.array(scenario.supports.nominal_m) - com)[None]
    return UncertaintySamples(
        supports_body=supports,
        mu_c=np.array([scenario.friction.mu_c_nominal]),
        offsets=np.zeros((1, 3)),
        velocity=VelocityErrors(switch_s=np.zeros((1, 2, 1)), vectors=np.zeros((1, 2, 1, 2))),
        vertex_set=np.zeros(1, dtype=bool),
    )


def primitive_rng(seed: int, primitive: str) -> np.random.Generator:
    """The generator of one primitive's samples: fixed by (seed, name), whatever else is verified with it."""
    return np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(primitive.encode("ascii"))]))


MEASURED_SIGMAS = 3.0
"""A calibration's RMS residual (or 1σ) times this is what the uncertainty set must cover of it."""


def measured_errors(scenario: Scenario) -> tuple[ErrorSpec, list[str]]:
    """The scenario's E_t, E_θ, E_v, each widened where a calibration measured more, and why, per widening.

    A calibrated cell still misses what its fit's residuals say (the tracker's noise, the base's drift) and what
    its scales are uncertain by: 3× the RMS position residual must lie within E_t, 3× the heading residual within
    E_θ, and 3σ of a wheel's scale at the wheel limit within E_v. A robustness proof on narrower bounds would be
    for a cell better than the one measured.
    """
    e = scenario.errors
    # Per ErrorSpec field: its value as widened so far.
    bound = {"E_t_m": e.E_t_m, "E_theta_rad": e.E_theta_rad, "E_v_m_s": e.E_v_m_s}
    notes: list[str] = []
    wheel = scenario.base.wheel_speed_max_m_s
    for c in scenario.calibration:
        # (field, the scenario key a lab edits, the bound the calibration needs, unit and scale shown, why)
        for field, key, need, unit, scale, what in (
            (
                "E_t_m",
                "E_t_m",
                MEASURED_SIGMAS * c.residual_m,
                "mm",
                1e3,
                f"{1e3 * c.residual_m:.1f} mm RMS position residual",
            ),
            (
                "E_theta_rad",
                "E_theta_deg",
                MEASURED_SIGMAS * c.residual_rad,
                "°",
                math.degrees(1.0),
                f"{math.degrees(c.residual_rad):.2f}° RMS heading residual",
            ),
            (
                "E_v_m_s",
                "E_v_m_s",
                MEASURED_SIGMAS * c.scale_sigma * wheel,
                "mm/s",
                1e3,
                f"{100 * c.scale_sigma:.2f} % 1σ wheel scale at {wheel:g} m/s",
            ),
        ):
            if need <= bound[field]:
                continue
            notes.append(
                f"errors.{key}: widened from {scale * bound[field]:.1f} to {scale * need:.1f} {unit} by the "
                f"calibration of {c.body} ({MEASURED_SIGMAS:g} x its {what}); widen it in the scenario for the cell "
                "as measured"
            )
            bound[field] = need
    return dataclasses.replace(e, **bound), notes
