"""Contact problems built from Table I rows: test inputs for the solver, shared by the tests and the benchmark.

They are test inputs, not product: they live with the tests (the benchmark imports them from here).
"""

from __future__ import annotations

import numpy as np

from geometry.linalg import F64, rot2
from geometry.part import PartGeometry
from messages.scenario import Scenario
from planner.primitives import primitive_geometry
from sim_backend.mechanics.contact_problem import build_problem, contact_geometry
from sim_backend.mechanics.contact_types import ContactProblem
from sim_backend.mechanics.support_friction import support_loads
from sim_backend.mechanics.supports import random_support_sets


def primitive_problem(
    scenario: Scenario,
    part: PartGeometry,
    name: str,
    *,
    supports_body: F64 | None = None,
    mu_s: float | None = None,
    mu_c: float | None = None,
    velocity_offsets: F64 | None = None,
    pose: F64 | None = None,
) -> ContactProblem:
    """The instantaneous problem of one primitive at its start (robots tangent), batch of one."""
    prim = primitive_geometry(part, scenario.primitive(name), scenario.robot.radius_m)
    pose_ = np.zeros(3) if pose is None else pose
    R = rot2(pose_[2])
    centres = (prim.start_centres @ R.T + pose_[:2])[None]
    vel = (prim.speeds[:, None] * prim.headings) @ R.T
    if velocity_offsets is not None:
        vel = vel + velocity_offsets
    sup = (
        (np.array(scenario.supports.nominal_m) - np.array(scenario.part.com_m))
        if supports_body is None
        else supports_body
    )
    weight = part.mass_kg * scenario.mechanics.g_m_s2
    mu_s_ = scenario.friction.mu_s_nominal if mu_s is None else mu_s
    mu_c_ = scenario.friction.mu_c_nominal if mu_c is None else mu_c
    geometry = contact_geometry(pose_[None], part.vertices, centres, scenario.robot.radius_m)
    return build_problem(
        pose_[None],
        geometry,
        vel[None],
        sup[None],
        mu_s_ * support_loads(sup[None], weight),
        np.array([mu_c_]),
        contact_gap_m=scenario.mechanics.contact_gap_m,
        smoothing=scenario.mechanics.smoothing,
        length_scale_m=part.circumradius_m,
        dt_s=None,
    )


def random_problems(
    scenario: Scenario, part: PartGeometry, count: int, seed: int, velocity_error_m_s: float
) -> list[ContactProblem]:
    """Random configurations: every Table I row, random supports, μ's, part pose and robot velocity errors."""
    rng = np.random.default_rng(seed)
    names = [p.name for p in scenario.primitives]
    supports = random_support_sets(part, count, scenario.supports.min_barycentric, rng)
    out = []
    for i in range(count):
        out.append(
            primitive_problem(
                scenario,
                part,
                names[i % len(names)],
                supports_body=supports[i],
                mu_s=float(rng.uniform(*scenario.friction.mu_s_range)),
                mu_c=float(rng.uniform(*scenario.friction.mu_c_range)),
                velocity_offsets=rng.uniform(-velocity_error_m_s, velocity_error_m_s, (2, 2)),
                pose=np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-np.pi, np.pi)]),
            )
        )
    return out


def stack_problems(problems: list[ContactProblem]) -> ContactProblem:
    """One batch from single problems."""

    def cat(name: str) -> F64:
        return np.concatenate([getattr(p, name) for p in problems], axis=0)

    return ContactProblem(
        normal_rows=cat("normal_rows"),
        tangent_rows=cat("tangent_rows"),
        normal_rhs=cat("normal_rhs"),
        tangent_rhs=cat("tangent_rhs"),
        active=np.concatenate([p.active for p in problems], axis=0),
        support_offsets=cat("support_offsets"),
        support_friction=cat("support_friction"),
        mu_c=cat("mu_c"),
        length_scale_m=cat("length_scale_m"),
        smoothing=problems[0].smoothing,
    )
