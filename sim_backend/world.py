"""The simulated cell: two differential-drive bases pushing the part under the exact quasi-static mechanics.

Step order (fixed; a replay of the same commands gives the same bits):
1. `command(j, left, right)` sets each base's wheel-speed command (clipped to the wheel limit, counted);
2. `solve(dt)` ramps the wheels toward their commands (acceleration limit) and solves the contact problem for
   the robots' average velocity over the coming step, propagating the previous mode pair while it still
   solves the problem (`solve_state_persistent`);
3. `advance(dt)`, once or in sub-steps, moves the robots (exact unicycle arcs plus their piecewise-constant
   velocity error, |e| ≤ E_v) and the part (the solved twist, held over the step).
The robots are kinematic, up to their traction: the part does not push them back, but a base asked to push
harder than `base.push_force_max_N` stalls. The step is solved again with that robot's motion into the part
removed (its wheels slip; it keeps its motion along the contact and its turning), and the robot moves as
stalled: it stops advancing while it pushes at its limit. An event `stall` marks each onset.

Time is the world's own: an integer `t_ns` advanced by `advance`; nothing here reads a clock.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from geometry.linalg import F64
from geometry.part import PartGeometry
from geometry.units import NS
from messages.control import Event
from messages.keys import PART_BODY
from messages.scenario import Scenario
from sim_backend.cell_errors import CellErrors
from sim_backend.mechanics.contact_types import ContactMode
from sim_backend.mechanics.stepper import (
    IMPLEMENTATIONS,
    ContactState,
    PartBatch,
    StepSettings,
    solve_state_persistent,
)
from sim_backend.mechanics.support_friction import support_loads
from sim_backend.mechanics.supports import random_support_sets
from sim_backend.velocity_bias import VelocityBias


@dataclass
class RobotState:
    """One simulated base.

    Attributes:
        x_m, y_m, psi_rad: pose [m, m, rad; world].
        left_m_s, right_m_s: actual wheel speeds [m/s] (what the wheels do: the command times the wheel's scale
            of `[sim_cell]`, ramped).
        cmd_left_m_s, cmd_right_m_s: commanded wheel speeds [m/s].
    """

    x_m: float
    y_m: float
    psi_rad: float
    left_m_s: float = 0.0
    right_m_s: float = 0.0
    cmd_left_m_s: float = 0.0
    cmd_right_m_s: float = 0.0


@dataclass
class ContactLog:
    """What the mechanics did over a run (for trial summaries).

    Attributes:
        steps: solves.
        enumerations: solves that enumerated every mode pair.
        no_solution_steps: steps without any solution (the part is held still; the robots overlap it).
        max_force_N: largest contact force of a propagated solution [N] (at most the bases' push limit).
        modes: count of propagated mode pairs, e.g. "stick/slp".
        stall_steps: per robot, steps it spent stalled.
        rigid_force_max_N: largest force the rigid contact asked of a base that stalled instead [N].
    """

    steps: int = 0
    enumerations: int = 0
    no_solution_steps: int = 0
    max_force_N: float = 0.0
    modes: dict[str, int] = field(default_factory=dict)
    stall_steps: list[int] = field(default_factory=lambda: [0, 0])
    rigid_force_max_N: float = 0.0


class SimWorld:
    """Two bases and the part; the physics is `sim_backend.mechanics`."""

    def __init__(
        self,
        scenario: Scenario,
        part: PartGeometry,
        rng: np.random.Generator,
        part_pose: tuple[float, float, float],
        robot_poses: tuple[tuple[float, float, float], tuple[float, float, float]],
        supports_body: F64 | None = None,
        cell_errors: CellErrors | None = None,
    ) -> None:
        """Draw this world's uncertain parameters from `rng` and place the bodies.

        Args:
            scenario: the cell.
            part: part geometry.
            rng: generator of every random draw of this world.
            part_pose: true part pose.
            robot_poses: true robot poses (x, y, ψ).
            supports_body: `(3, 2)` support points [m; body frame]; drawn from E_s when None.
            cell_errors: the bases' wheel scales and wheel bases (`[sim_cell]`); None: the nominal bases.
        """
        self.scenario = scenario
        self.part = part
        fr, er = scenario.friction, scenario.errors
        if supports_body is None:
            supports_body = random_support_sets(part, 1, scenario.supports.min_barycentric, rng)[0]
        self.supports_body = np.asarray(supports_body, dtype=np.float64)
        self.mu_s = float(rng.uniform(*fr.mu_s_range))
        self.mu_c = float(rng.uniform(*fr.mu_c_range))
        weight = part.mass_kg * scenario.mechanics.g_m_s2
        self._batch = PartBatch(
            vertices_body=part.vertices,
            supports_body=self.supports_body[None],
            support_friction_N=self.mu_s * support_loads(self.supports_body[None], weight),
            mu_c=np.array([self.mu_c]),
        )
        self._settings = StepSettings(
            dt_s=scenario.mechanics.dt_s,
            robot_radius_m=scenario.robot.radius_m,
            contact_gap_m=scenario.mechanics.contact_gap_m,
            smoothing=scenario.mechanics.smoothing,
            length_scale_m=part.circumradius_m,
            implementation=IMPLEMENTATIONS[scenario.mechanics.implementation],
        )
        self._bias = [
            VelocityBias(rng, er.E_v_m_s, scenario.sampling.dwell_mean_s, scenario.sampling.boundary_fraction)
            for _ in range(2)
        ]
        errs = cell_errors if cell_errors is not None else CellErrors.nominal(scenario)
        # Per base: (left wheel scale, right wheel scale, wheel base): what its wheels really do with a command.
        self._wheels = [(e.left_scale, e.right_scale, e.wheel_base_m) for e in errs.bases]
        self.t_ns = 0
        self.part_pose: tuple[float, float, float] = (float(part_pose[0]), float(part_pose[1]), float(part_pose[2]))
        self.robots = [RobotState(*map(float, p)) for p in robot_poses]
        self._twist: tuple[float, float, float] = (0.0, 0.0, 0.0)
        # Per robot over the current step: unicycle speed and spin, and the velocity error.
        self._motion: list[tuple[float, float, float, float]] = [(0.0, 0.0, 0.0, 0.0)] * 2
        # `advance`'s coefficients for the current velocities and one dt; None when the velocities changed.
        self._steps: _Steps | None = None
        self.state: ContactState | None = None
        self.log = ContactLog()
        self.wheel_clips = 0
        self._settings_for: dict[float, StepSettings] = {}
        self._stalled = [False, False]
        self.events: list[Event] = []  # stall onsets, for the caller to take (and clear)

    @property
    def t_s(self) -> float:
        """World time [s]."""
        return self.t_ns / NS

    def command(self, j: int, left_m_s: float, right_m_s: float) -> None:
        """Set base j's wheel-speed command, clipped to the wheel limit (each clip is counted)."""
        lim = self.scenario.base.wheel_speed_max_m_s
        if abs(left_m_s) > lim or abs(right_m_s) > lim:
            self.wheel_clips += 1
        r = self.robots[j]
        r.cmd_left_m_s = max(-lim, min(lim, left_m_s))
        r.cmd_right_m_s = max(-lim, min(lim, right_m_s))

    def encoder_speeds(self, j: int) -> tuple[float, float]:
        """Base j's wheel speeds as its encoders report them [m/s]: counted in wheel turns and converted with the
        nominal wheel, so a wheel whose scale is off (a worn tyre) reports its command's speed, not its own."""
        r = self.robots[j]
        scale_l, scale_r, _ = self._wheels[j]
        return r.left_m_s / scale_l, r.right_m_s / scale_r

    def solve(self, dt: float) -> ContactState | None:
        """Ramp the wheels over `dt` and solve the contact problem for the step's average robot velocities.

        Returns None (part at rest) when neither robot can reach the part's circumscribed circle in this step.
        """
        # Scalar code on Python floats: this runs once per control tick, and numpy's per-call cost on 2-element
        # arrays was most of a step's cost outside the contact solver. The arithmetic is the same as before.
        step = self.scenario.base.wheel_accel_max_m_s2 * dt
        t = self.t_ns / NS
        motion = self._motion
        self._steps = None
        flat: list[float] = []  # centres, then velocities, then spins, as the arrays below lay them out
        for j, r in enumerate(self.robots):
            scale_l, scale_r, b = self._wheels[j]
            left0, right0 = r.left_m_s, r.right_m_s
            r.left_m_s = left1 = left0 + max(-step, min(step, r.cmd_left_m_s * scale_l - left0))
            r.right_m_s = right1 = right0 + max(-step, min(step, r.cmd_right_m_s * scale_r - right0))
            left = 0.5 * (left0 + left1)
            right = 0.5 * (right0 + right1)
            v = 0.5 * (left + right)
            om = (right - left) / b
            ex, ey = self._bias[j].at(t)
            motion[j] = (v, om, ex, ey)
            # Velocity of the disk centre in the world: the unicycle's plus the base's velocity error.
            flat += (r.x_m, r.y_m, v * math.cos(r.psi_rad) + ex, v * math.sin(r.psi_rad) + ey, om)
        if self._far(dt):
            # Neither disk can reach the part within this step: it stays at rest, no contact problem to solve.
            self.state = None
            self._twist = (0.0, 0.0, 0.0)
            return None
        x0, y0, vx0, vy0, om0, x1, y1, vx1, vy1, om1 = flat
        px, py, pth = self.part_pose
        # One array from a flat tuple and contiguous views of it: a third of the cost of four np.array calls on
        # nested lists, the same float64 values.
        buf = np.array((x0, y0, x1, y1, vx0, vy0, vx1, vy1, om0, om1, px, py, pth))
        centres = buf[0:4].reshape(_ROBOTS_2D)
        vel = buf[4:8].reshape(_ROBOTS_2D)
        spins = buf[8:10].reshape(_ROBOTS_1D)
        pose = buf[10:13].reshape(_POSE)
        settings = self._settings_for.get(dt)
        if settings is None:
            settings = self._settings if dt == self._settings.dt_s else _with_dt(self._settings, dt)
            self._settings_for[dt] = settings
        state = solve_state_persistent(pose, centres, vel, self._batch, settings, self.state, robot_spins=spins)
        if state.at_rest:
            # No contact active: zero twist and forces, nothing to stall or count but the step (most steps).
            self._stalled = [False, False]
            self.state = state
            self._twist = (0.0, 0.0, 0.0)
            self.log.steps += 1
            return state
        forces = _robot_forces(state)
        limit = self.scenario.base.push_force_max_N
        stalled = [False, False]
        if forces[0] > limit or forces[1] > limit:
            state, stalled = self._stall(state, forces, limit, pose, centres, vel, spins, settings)
        self._note_stalls(stalled, limit)
        self.state = state
        tw = state.twist.tolist()[0]
        self._twist = (tw[0], tw[1], tw[2])
        self._log(state)
        return state

    def _stall(
        self,
        state: ContactState,
        forces: list[float],
        limit: float,
        pose: F64,
        centres: F64,
        vel: F64,
        spins: F64,
        settings: StepSettings,
    ) -> tuple[ContactState, list[bool]]:
        """Re-solve the step with each base over its limit stalled: its velocity into the part removed.

        A stalled base's wheels slip: it keeps its motion along the contact and its turning, and pushes at its
        limit. If the re-solved step asks too much of the other base, it stalls too; with both stalled and the
        forces still over the limit (no motion of the robots into the part is left to cause them), the part is
        held at rest.
        """
        stalled = [False, False]
        rigid = max(forces)
        vel = vel.copy()
        for _ in range(2):
            newly = [j for j in range(2) if forces[j] > limit and not stalled[j]]
            if not newly:
                break
            for j in newly:
                stalled[j] = True
                n = state.geometry.normal[0, j]  # robot → part
                into = float(vel[0, j] @ n)
                if into > 0.0:
                    vel[0, j] -= into * n
                _, om, _, _ = self._motion[j]
                # The stalled robot's centre moves with the re-solved velocity: a plain translation over the step.
                self._motion[j] = (0.0, om, float(vel[0, j, 0]), float(vel[0, j, 1]))
            state = solve_state_persistent(pose, centres, vel, self._batch, settings, self.state, robot_spins=spins)
            forces = _robot_forces(state)
            rigid = max(rigid, *forces)
        self.log.rigid_force_max_N = max(self.log.rigid_force_max_N, rigid)
        if max(forces) > limit:
            state = dataclasses.replace(state, twist=np.zeros_like(state.twist))
        return state, stalled

    def _note_stalls(self, stalled: list[bool], limit: float) -> None:
        for j in range(2):
            if stalled[j]:
                self.log.stall_steps[j] += 1
                if not self._stalled[j]:
                    detail = f"base {j + 1} stalls: the push asked more than its {limit:g} N limit"
                    self.events.append(Event(self.t_ns, f"world.r{j + 1}", "stall", detail))
            self._stalled[j] = stalled[j]

    def _far(self, dt: float) -> bool:
        reach = self.part.circumradius_m + self.scenario.robot.radius_m + self.scenario.mechanics.contact_gap_m
        px, py, _ = self.part_pose
        for j, r in enumerate(self.robots):
            v, _, ex, ey = self._motion[j]
            travel = (abs(v) + math.hypot(ex, ey)) * dt
            if math.hypot(r.x_m - px, r.y_m - py) <= reach + travel:
                return False
        return True

    def _log(self, state: ContactState) -> None:
        log = self.log
        log.steps += 1
        log.enumerations += int(state.complete)
        c = int(state.chosen[0])
        if c < 0:
            log.no_solution_steps += 1
            return
        m = state.solutions.modes[c].tolist()
        if m != _SEP_SEP:
            key = _MODE_KEYS[m[0], m[1]]
            log.modes[key] = log.modes.get(key, 0) + 1
        f0, f1 = state.solutions.force_max[0, c].tolist()
        # np.max of the pair: NaN if either is NaN; a non-finite largest force is not logged. A base pushes with
        # at most its limit: a stalled step's forces are the limit's (the rigid solve asked more).
        force = math.nan if (math.isnan(f0) or math.isnan(f1)) else max(f0, f1)
        if math.isfinite(force):
            log.max_force_N = max(log.max_force_N, min(force, self.scenario.base.push_force_max_N))

    def advance(self, dt: float) -> None:
        """Move robots and part over `dt` with the velocities of the last `solve`.

        Each body moves exactly under a constant body twist (its velocity turning with it): by
        (sin(ω dt)/ω) v + ((1 − cos(ω dt))/ω) J v, or dt v + (ω dt²/2) J v for |ω dt| < 1e-9.
        """
        # Written out rather than one helper, and the step's coefficients kept while the velocities and dt stay
        # (a control tick advances in several equal sub-steps): this runs once per tracker frame.
        steps = self._steps
        if steps is None or steps[0] != dt:
            steps = self._steps = self._step_coefficients(dt)
        _, robots, (vx, vy, a, sa, ca), dt_ns = steps
        for r, (v, ar, sar, car, exdt, eydt) in zip(self.robots, robots, strict=True):
            psi = r.psi_rad
            # The unicycle's velocity turns with its heading; the velocity error is a plain translation.
            rvx, rvy = v * math.cos(psi), v * math.sin(psi)
            r.x_m = r.x_m + sar * rvx - car * rvy + exdt
            r.y_m = r.y_m + car * rvx + sar * rvy + eydt
            r.psi_rad = psi + ar
        x, y, th = self.part_pose
        self.part_pose = (x + sa * vx - ca * vy, y + ca * vx + sa * vy, th + a)
        self.t_ns += dt_ns

    def _step_coefficients(self, dt: float) -> _Steps:
        robots = []
        for v, om, ex, ey in self._motion:
            a, sa, ca = _arc(om, dt)
            robots.append((v, a, sa, ca, ex * dt, ey * dt))
        vx, vy, om = self._twist
        return dt, robots, (vx, vy, *_arc(om, dt)), round(dt * NS)

    def truth(self) -> dict[str, tuple[float, float, float]]:
        """True poses of every body, by name: the part, then each robot (`Scenario.bodies`)."""
        return {
            PART_BODY: self.part_pose,
            **{rid: (r.x_m, r.y_m, r.psi_rad) for rid, r in zip(self.scenario.robot_ids, self.robots, strict=True)},
        }

    def contact_normals(self) -> tuple[float, float]:
        """Normal forces of the propagated solution (0 where a contact is open) [N]."""
        if self.state is None or int(self.state.chosen[0]) < 0:
            return 0.0, 0.0
        ln = self.state.solutions.lambda_n[0, int(self.state.chosen[0])]
        return float(ln[0]), float(ln[1])

    def contact_tangentials(self) -> tuple[float, float]:
        """Tangential (friction) forces of the propagated solution [N]."""
        if self.state is None or int(self.state.chosen[0]) < 0:
            return 0.0, 0.0
        lt = self.state.solutions.lambda_t[0, int(self.state.chosen[0])]
        return float(lt[0]), float(lt[1])

    def gaps(self) -> tuple[float, float]:
        """Robot–part gaps at the last solve [m]."""
        if self.state is None:
            return math.inf, math.inf
        g = self.state.geometry.gap[0]
        return float(g[0]), float(g[1])


def _robot_forces(state: ContactState) -> list[float]:
    """Largest |F_j| of each robot's contact in the propagated solution [N] (0 without one; for a family of
    solutions its largest, so a stall is never missed)."""
    c = int(state.chosen[0])
    if c < 0:
        return [0.0, 0.0]
    forces: list[float] = state.solutions.force_max[0, c].tolist()
    return forces


def _arc(om: float, dt: float) -> tuple[float, float, float]:
    """(ω dt, sin(ω dt)/ω, (1 − cos(ω dt))/ω) of a constant body twist, the series below |ω dt| = 1e-9."""
    a = om * dt
    if abs(a) < 1e-9:
        return a, dt, 0.5 * a * dt
    return a, math.sin(a) / om, (1.0 - math.cos(a)) / om


_Steps = tuple[
    float, list[tuple[float, float, float, float, float, float]], tuple[float, float, float, float, float], int
]
"""dt; per robot (v, ω dt, sin(ω dt)/ω, (1 − cos(ω dt))/ω, e_x dt, e_y dt); the part's (v_x, v_y, ω dt, …); dt [ns]."""

_ROBOTS_2D = (1, 2, 2)
_ROBOTS_1D = (1, 2)
_POSE = (1, 3)
# `ContactLog.modes` keys by mode pair, e.g. "stick/slp"; the sep/sep pair is not counted.
_SEP_SEP = [int(ContactMode.SEP), int(ContactMode.SEP)]
_MODE_KEYS = {(int(a), int(b)): f"{a.label}/{b.label}" for a in ContactMode for b in ContactMode}


def _with_dt(settings: StepSettings, dt: float) -> StepSettings:
    import dataclasses

    return dataclasses.replace(settings, dt_s=dt)
