"""One push in MuJoCo: the model of `crosscheck.mjcf`, the robots driven along given paths, the part's pose read.

The robots follow piecewise-linear centre paths (the quasi-static rollout's own, `crosscheck.compare`): before
every step their joint positions and velocities are set to the path's, so they are kinematic, as the
quasi-static model's position-controlled robots are, and the solver still knows how fast they move. After the
robots stop, the part may coast on (its momentum against the support friction); its pose is read once it is
at rest, which is what a tracker in the lab sees after a push.

Imports `mujoco` (the `mujoco` extra): only `crosscheck.compare` and the command import this module, lazily.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from crosscheck.mjcf import ModelSettings, PushSetup, push_model
from geometry.linalg import F64
from geometry.part import PartGeometry
from geometry.se2 import wrap_angle
from sim_backend.mechanics.support_friction import support_loads


@dataclass(frozen=True)
class RobotPaths:
    """Both robots' centre paths, linear between knots.

    Attributes:
        times_s: `(K + 1,)` increasing knot times from 0 [s].
        centres: `(K + 1, 2, 2)` robot centres at the knots [m; planned frame].
    """

    times_s: F64
    centres: F64

    @property
    def duration_s(self) -> float:
        """Time of the last knot [s]."""
        return float(self.times_s[-1])


@dataclass(frozen=True)
class MujocoPush:
    """The outcome of one push in MuJoCo.

    Attributes:
        final_pose: (x [m], y [m], θ [rad]) of the part at rest after the push (planned frame; θ unwrapped
            from the start).
        release_pose: the same when the robots stop.
        coast_s: time from the robots' stop to the part's rest (or to `ModelSettings.coast_max_s`) [s].
        rested: the part came to rest within `coast_max_s`.
        max_tilt_rad: largest tilt of the part from the floor plane during the push [rad] (it should stay
            tiny: the comparison is planar).
        steps: MuJoCo steps taken.
    """

    final_pose: F64
    release_pose: F64
    coast_s: float
    rested: bool
    max_tilt_rad: float
    steps: int


def _yaw_and_tilt(quat: F64) -> tuple[float, float]:
    w, x, y, z = (float(q) for q in quat)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    # The body z axis's angle from the world z axis: cos = 1 − 2(x² + y²).
    tilt = math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y))))
    return yaw, tilt


class _AppliedSupports:
    """The support friction of the planar model: Coulomb at each support's Eq. 2 load, against its velocity.

    Regularised as μ_s w_i v_i / sqrt(|v_i|² + ε²), the law of `sim_backend.mechanics.support_friction` with a
    slip speed ε large enough for MuJoCo's explicit treatment of applied forces to stay stable.
    """

    def __init__(self, part: PartGeometry, g_m_s2: float, setup: PushSetup, slip_m_s: float) -> None:
        self.supports = setup.supports_body
        self.friction_N = setup.mu_s * support_loads(setup.supports_body[None], part.mass_kg * g_m_s2)[0]
        self.slip2 = slip_m_s**2

    def generalized(self, theta: float, velocity: F64) -> F64:
        """(F_x [N], F_y [N], τ [N m]) on the part's planar joints for its velocity (v_x, v_y, ω)."""
        c, s = math.cos(theta), math.sin(theta)
        arm = self.supports @ np.array([[c, s], [-s, c]])  # supports relative to the COM, world axes
        vx = velocity[0] - velocity[2] * arm[:, 1]
        vy = velocity[1] + velocity[2] * arm[:, 0]
        scale = self.friction_N / np.sqrt(vx * vx + vy * vy + self.slip2)
        fx, fy = -scale * vx, -scale * vy
        return np.array([np.sum(fx), np.sum(fy), np.sum(arm[:, 0] * fy - arm[:, 1] * fx)])


def _robot_references(paths: RobotPaths, dt: float) -> tuple[F64, F64]:
    """Robot positions at the start of every step and velocities over it, `(S, 4)` each (x0 y0 x1 y1)."""
    steps = max(1, math.ceil(paths.duration_s / dt - 1e-9))
    t = np.minimum(np.arange(steps + 1) * dt, paths.duration_s)
    flat = paths.centres.reshape(len(paths.times_s), 4)
    pos = np.column_stack([np.interp(t, paths.times_s, flat[:, i]) for i in range(4)])
    vel = np.diff(pos, axis=0) / dt
    return pos[:-1], vel


def run_push(
    part: PartGeometry,
    robot_radius_m: float,
    g_m_s2: float,
    setup: PushSetup,
    paths: RobotPaths,
    settings: ModelSettings | None = None,
) -> MujocoPush:
    """Push `part` (start pose, supports and friction of `setup`) with robots along `paths` in MuJoCo."""
    s = settings or ModelSettings()
    model = mujoco.MjModel.from_xml_string(push_model(part, robot_radius_m, g_m_s2, setup, s))
    data = mujoco.MjData(model)
    joint = model.joint
    robot_q = np.array([model.jnt_qposadr[joint(f"robot{j}_{a}").id] for j in range(2) for a in "xy"])
    robot_v = np.array([model.jnt_dofadr[joint(f"robot{j}_{a}").id] for j in range(2) for a in "xy"])
    spheres = s.supports == "spheres"
    first = "part" if spheres else "part_x"
    part_q = model.jnt_qposadr[joint(first).id]
    part_v = model.jnt_dofadr[joint(first).id]
    start_pose = setup.part_pose.astype(np.float64)
    applied = None if spheres else _AppliedSupports(part, g_m_s2, setup, s.support_slip_m_s)
    dt = float(model.opt.timestep)
    # The joints hold displacements from the robots' start centres (their bodies' positions).
    start = setup.robot_starts.reshape(4)
    ref_pos, ref_vel = _robot_references(paths, dt)
    ref_pos = ref_pos - start
    end_pos = paths.centres[-1].reshape(4) - start
    reach = part.circumradius_m

    yaw = float(setup.part_pose[2])
    previous_yaw = yaw
    max_tilt = 0.0
    steps = 0

    def advance(q: F64 | None, v: F64 | None) -> None:
        nonlocal yaw, previous_yaw, max_tilt, steps
        data.qpos[robot_q] = end_pos if q is None else q
        data.qvel[robot_v] = 0.0 if v is None else v
        if applied is not None:
            theta = start_pose[2] + data.qpos[part_q + 2]
            data.qfrc_applied[part_v : part_v + 3] = applied.generalized(theta, data.qvel[part_v : part_v + 3])
        mujoco.mj_step(model, data)
        steps += 1
        if not spheres:
            yaw = float(start_pose[2] + data.qpos[part_q + 2])
            return
        now, tilt = _yaw_and_tilt(data.qpos[part_q + 3 : part_q + 7])
        # Unwrap: the part turns far less than π in one step.
        yaw += wrap_angle(now - previous_yaw)
        previous_yaw = now
        max_tilt = max(max_tilt, tilt)

    def pose() -> F64:
        if spheres:
            return np.array([data.qpos[part_q], data.qpos[part_q + 1], yaw])
        return np.array([start_pose[0] + data.qpos[part_q], start_pose[1] + data.qpos[part_q + 1], yaw])

    def speed() -> float:
        vx, vy = data.qvel[part_v], data.qvel[part_v + 1]
        omega = data.qvel[part_v + (5 if spheres else 2)]
        return float(math.hypot(vx, vy) + abs(omega) * reach)

    zero = np.zeros(4)
    for _ in range(round(s.settle_s / dt)):
        advance(zero, None)
    for k in range(len(ref_vel)):
        advance(ref_pos[k], ref_vel[k])
    release = pose()
    coast_steps = 0
    rested = False
    while coast_steps * dt < s.coast_max_s:
        advance(None, None)
        coast_steps += 1
        if speed() < s.rest_speed_m_s:
            rested = True
            break
    final = pose()
    return MujocoPush(
        final_pose=final,
        release_pose=release,
        coast_s=coast_steps * dt,
        rested=rested,
        max_tilt_rad=max_tilt,
        steps=steps,
    )
