"""Scenario: the typed description of one cell (part, robots, uncertainty, Φ thresholds, primitives, task).

A scenario is loaded from TOML by the runtime (`tandem.config.scenario_file`) and handed to the libraries as these
frozen dataclasses; libraries never see dicts. It is also written verbatim into every run log, which is why
it lives in `messages`.

Conventions (stated once here, referred to everywhere else):
- Units are SI: metres, seconds, newtons, radians, unless a field name says otherwise (`_deg`).
- Angles are counter-clockwise positive.
- The *drawing frame* is the frame the part's vertices are written in (docs/physics.md §1.2: outer corner of the L
  at the origin). The *body frame* has its origin at the centre of mass and the drawing frame's axes
  (paper §III-B). A part pose q = (x, y, theta) places the body frame in the world frame.
- Vertices are listed clockwise (interior on the right); edge k runs from vertex k to vertex k+1 (mod n).

A field's default here is the only definition of that optional value: where a scenario file leaves the key
out, the loader takes the dataclass default, and other readers (`tandem contact`) take theirs from here too.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Literal

from messages.keys import DEFAULT_ROBOT_IDS, body_names

Point = tuple[float, float]

PrimitiveKind = Literal["translation", "rotation"]
Eq8Form = Literal["printed", "energy"]
BoundsForm = Literal["printed", "corrected"]

#: Canonical primitive names of Table I, in table order (+X, +Y, −X, −Y, +θ, −θ). ASCII, never a leading dash.
TABLE_I_NAMES: tuple[str, ...] = ("x+", "y+", "x-", "y-", "theta+", "theta-")


def field_default(cls: type[Any], name: str) -> Any:
    """The default of field `name` of dataclass `cls` (for a field with a default factory, a fresh value).

    The one place a reader of scenarios (the loader, a command) gets an optional value from.

    Raises:
        TypeError: `cls` has no field `name`, or that field has no default.
    """
    for f in dataclasses.fields(cls):
        if f.name != name:
            continue
        if f.default is not dataclasses.MISSING:
            return f.default
        if f.default_factory is not dataclasses.MISSING:
            return f.default_factory()
        break
    msg = f"{cls.__name__}.{name} has no default"
    raise TypeError(msg)


@dataclass(frozen=True)
class PartSpec:
    """The pushed part: a simple polygon, its mass and centre of mass.

    Attributes:
        vertices_m: polygon vertices [m; drawing frame], clockwise.
        mass_kg: part mass [kg].
        com_m: centre of mass [m; drawing frame]; the polygon centroid unless the file gives it.
    """

    vertices_m: tuple[Point, ...]
    mass_kg: float
    com_m: Point


@dataclass(frozen=True)
class RobotSpec:
    """A circular differential-drive pusher.

    Attributes:
        radius_m: disk radius [m].
        mass_kg: robot mass [kg] (recorded; the quasi-static model does not use it).
        ids: the team's robots, by name (keys, identities, tracker bodies): two, as the mechanics has them.
    """

    radius_m: float
    mass_kg: float
    ids: tuple[str, str] = DEFAULT_ROBOT_IDS


@dataclass(frozen=True)
class FrictionSpec:
    """Friction coefficients: the compact set E_f of §III-C and the nominal values.

    Attributes:
        mu_s_range: part–floor coefficient interval [lo, hi].
        mu_s_nominal: nominal part–floor coefficient.
        mu_c_range: robot–part coefficient interval [lo, hi].
        mu_c_nominal: nominal robot–part coefficient.
    """

    mu_s_range: Point
    mu_s_nominal: float
    mu_c_range: Point
    mu_c_nominal: float


@dataclass(frozen=True)
class ErrorSpec:
    """Sensing and actuation error bounds of §III-C / §V-A.

    Attributes:
        E_t_m: part position sensing error [m].
        E_theta_rad: part orientation sensing error [rad].
        E_d_m: bound on the error of the robots' relative position [m].
        E_v_m_s: bound on each robot's velocity error [m/s].
    """

    E_t_m: float
    E_theta_rad: float
    E_d_m: float
    E_v_m_s: float


@dataclass(frozen=True)
class SupportSpec:
    """The support-point uncertainty set E_s.

    Attributes:
        nominal_m: the nominal three support points [m; drawing frame].
        min_barycentric: every sampled support triangle must hold the COM with all barycentric weights at least
            this (docs/physics.md §3.2: COM strictly inside).
        include_vertex_sets: add every admissible triple of part vertices as a deterministic extreme sample
            (they maximise the friction moment and bound the force check).
    """

    nominal_m: tuple[Point, Point, Point]
    min_barycentric: float = 0.05
    include_vertex_sets: bool = True


@dataclass(frozen=True)
class PhiSpec:
    """Thresholds of the robustness property Φ (paper Eqs. 8–10, docs/physics.md §3.1).

    Attributes:
        lambda_min_N: Eq. 10 as a margin: each normal force must stay at least this [N].
        t_max_N: Eq. 9: contact force magnitude limit [N], checked at the worst-case (largest) μ_s.
        eq8_form: `energy` (the default): the kinetic-energy form ½ m v² ≤ c·μ_s·m·g·E_t, i.e.
            v² ≤ 2c·E_t·g·μ_s (and ρ_g·ω² ≤ 2c·E_θ·g·μ_s), the condition the paper's text derives and its
            10 ± 1 cm/s satisfies; `printed`: v² ≤ c·E_t·g·μ_s and ρ_g·ω² ≤ c·E_θ·g·μ_s as Eq. 8 is printed.
            Checked at the smallest μ_s.
        eq8_factor: the factor c ("≪" would be a c well below 1).
        vertex_clearance_m: each contact must stay on its nominal edge at least this far from both ends.

    `eq8_form` and `eq8_factor` have defaults, so they are keyword-only (the required `vertex_clearance_m`
    follows them).
    """

    lambda_min_N: float
    t_max_N: float
    eq8_form: Eq8Form = field(default="energy", kw_only=True)
    eq8_factor: float = field(default=1.0, kw_only=True)
    vertex_clearance_m: float


@dataclass(frozen=True)
class SamplingSpec:
    """How the Monte Carlo robustness check draws from the uncertainty set (docs/physics.md §3.2).

    Attributes:
        boundary_fraction: probability that a scalar uncertain quantity is drawn on the boundary of its set
            (violations are monotone in them, so the boundary is where failures live).
        dwell_mean_s: mean dwell time of the piecewise-constant robot velocity error [s].
    """

    boundary_fraction: float = 0.5
    dwell_mean_s: float = 2.0


@dataclass(frozen=True)
class MechanicsSpec:
    """Numerical settings of the quasi-static simulator (docs/physics.md §2.4).

    Attributes:
        dt_s: integration step [s].
        g_m_s2: gravitational acceleration [m/s²].
        contact_gap_m: a robot closer than this to the part is an active contact [m].
        smoothing: dimensionless ε of the regularised support friction (see
            `sim_backend.mechanics.support_friction`).
        implementation: which implementation of the same mechanics runs: `compiled` (the product's numba
            kernels) or `reference` (their numpy references, bit for bit the same results and many times slower:
            for benchmarks and for debugging the kernels).
    """

    dt_s: float = 0.05
    g_m_s2: float = 9.81
    contact_gap_m: float = 0.005
    smoothing: float = 1e-5
    implementation: Literal["compiled", "reference"] = "compiled"


@dataclass(frozen=True)
class BoundsSpec:
    """Settings of the reachable-set bounds (Eqs. 12–17, docs/physics.md §4).

    Attributes:
        form: `corrected` (default) or `printed`.
        ratchet_m: Δd of Eq. 12 as printed (undefined in the paper; the corrected form derives it) [m]. No
            default here: a scenario file that leaves it out gets its own `errors.E_d_m`.
        overshoot_m: δ_os, allowance for overshoot along the push in the corrected Eq. 13 [m].

    `form` has a default, so it is keyword-only (the required `ratchet_m` follows it).
    """

    form: BoundsForm = field(default="corrected", kw_only=True)
    ratchet_m: float
    overshoot_m: float = 0.0


@dataclass(frozen=True)
class BaseSpec:
    """A differential-drive base (defaults: an iRobot Create 2).

    Attributes:
        wheel_base_m: distance between the wheels [m].
        wheel_speed_max_m_s: wheel ground-speed limit [m/s].
        wheel_accel_max_m_s2: wheel acceleration limit of the simulated base [m/s²].
        push_force_max_N: the largest contact force the base can push with before its drive wheels slip (its
            traction limit; docs/physics.md "Robots are not infinitely strong"): a simulated base asked for
            more stalls. The default is a Create 2 carrying 8.6 kg: 0.5 (rubber on a lab floor) × 0.7 (the
            share of the weight on the drive wheels) × 8.6 kg × 9.81 m/s² ≈ 30 N.
    """

    wheel_base_m: float = 0.235
    wheel_speed_max_m_s: float = 0.5
    wheel_accel_max_m_s2: float = 1.0
    push_force_max_N: float = 30.0


@dataclass(frozen=True)
class TrackerSpec:
    """The (simulated) overhead tracker.

    Attributes:
        rate_hz: frame rate [Hz].
        bias_fraction: share of the error bound (E_t, E_θ) that is a per-body constant bias; the rest is
            per-frame jitter, so every error stays within E_t, E_θ.
        latency_s: delay from capture to delivery [s].
        dropout_probability: probability that a body is missing from a frame.
    """

    rate_hz: float = 100.0
    bias_fraction: float = 0.75
    latency_s: float = 0.0
    dropout_probability: float = 0.0


@dataclass(frozen=True)
class CalibrationSpec:
    """What `tandem calibrate` measured of one body (`[calibration.<body>]`); the control uses it in place of
    the nominal values.

    Attributes:
        body: a robot id, or `part`.
        left_scale, right_scale: actual wheel speed per commanded (robots) [1].
        wheel_base_m: effective wheel base (robots; None: the scenario's `base.wheel_base_m`) [m].
        marker: the tracker marker's pose in the body's frame (x [m], y [m], θ [rad]).
        latency_s: how late the tracker's poses reach this robot's control [s].
        residual_m, residual_rad: the fit's RMS residuals, what the model still misses of the cell [m, rad].
        scale_sigma: the larger 1σ of the two wheel scales [1].
    """

    body: str
    left_scale: float = 1.0
    right_scale: float = 1.0
    wheel_base_m: float | None = None
    marker: tuple[float, float, float] = (0.0, 0.0, 0.0)
    latency_s: float = 0.0
    residual_m: float = 0.0
    residual_rad: float = 0.0
    scale_sigma: float = 0.0


@dataclass(frozen=True)
class SimCellSpec:
    """The errors a real cell has that the simulated backend gives its bases and tracker (`[sim_cell]`).

    Only the simulated backend reads these; the controller, the model and the bounds do not know them (as they do
    not know a real cell's until it is calibrated). Each run draws its own from its seed: per base and wheel, per
    marker, per daemon host. All zero (the default): the simulated cell is the nominal one.

    Attributes:
        wheel_scale_max: each wheel's speed is its command times (1 + u), u uniform in ±this (fraction).
        wheel_base_error_max: each base's effective wheel base is the nominal times (1 + u), u in ±this.
        marker_offset_max_m: each robot's tracker marker sits this far at most from its axle centre [m] (uniform
            in the disk).
        marker_heading_max_rad: and is turned by at most this about the base's heading [rad] (uniform).
        part_marker_offset_max_m: the part's marker's offset from its drawing frame, at most [m].
        part_marker_heading_max_rad: its heading offset, at most [rad].
        latency_max_s: the run's tracker latency, uniform in [0, this], on top of `tracker.latency_s` [s].
        jitter_s: each frame's further delay, uniform in [0, this]; frames still arrive in order [s].
        clock_offset_max_s: each daemon host's clock against the tracker's, uniform in ±this [s].
    """

    wheel_scale_max: float = 0.0
    wheel_base_error_max: float = 0.0
    marker_offset_max_m: float = 0.0
    marker_heading_max_rad: float = 0.0
    part_marker_offset_max_m: float = 0.0
    part_marker_heading_max_rad: float = 0.0
    latency_max_s: float = 0.0
    jitter_s: float = 0.0
    clock_offset_max_s: float = 0.0


@dataclass(frozen=True)
class ControlSpec:
    """The per-robot trajectory follower and the primitive sequencer (docs/physics.md §5.3, §6).

    Attributes:
        rate_hz: control loop rate [Hz].
        gain_per_s: k of the point-offset feedback linearisation, ė = −k e [1/s].
        offset_m: ℓ, distance of the controlled point ahead of the axle [m] (≤ the robot radius).
        accel_m_s2: acceleration of every trapezoidal speed profile [m/s²].
        approach_gap_m: δ_a, gap between robot and part at the start of a push [m].
        retreat_m: backing-off distance after a push [m].
        clearance_margin_m: margin of the transition circle beyond part circumradius + robot radius [m].
        obstacle_margin_m: clearance the robots' planned runs keep from obstacles and walls beyond their radius:
            room for their tracking error (tracker bias up to 0.75 E_t, the E_v/k lag, turn transients) [m].
        transit_speed_m_s: cruise speed of transitions [m/s].
        transit_accel_m_s2: acceleration of transitions [m/s²].
        turn_rate_rad_s: planned turning rate at the corners of a transition [rad/s].
        lead_in_m: straight run along the push heading before the approach pose, so the robot arrives aligned [m].
        start_slack_s: margin added to the longer transition when choosing the common start time [s].
        sense_window_s: the part pose is the average of this much tracking before a primitive [s].
        stale_after_s: a body unseen for longer is stale [s].
        max_body_speed_m_s: samples implying a faster body are outliers [m/s].
        max_body_spin_rad_s: samples implying a faster spin are outliers [rad/s].
    """

    rate_hz: float = 25.0
    gain_per_s: float = 2.0
    offset_m: float = 0.1
    accel_m_s2: float = 0.05
    approach_gap_m: float = 0.05
    retreat_m: float = 0.1
    clearance_margin_m: float = 0.1
    obstacle_margin_m: float = 0.05
    transit_speed_m_s: float = 0.15
    transit_accel_m_s2: float = 0.2
    turn_rate_rad_s: float = 1.0
    lead_in_m: float = 0.2
    start_slack_s: float = 0.5
    sense_window_s: float = 0.5
    stale_after_s: float = 0.2
    max_body_speed_m_s: float = 1.0
    max_body_spin_rad_s: float = 4.0


@dataclass(frozen=True)
class PlanningSpec:
    """The path planner (OMPL).

    Attributes:
        planner: `rrtconnect` (default; reproducible with a seed) or `prm`.
        time_limit_s: planning effort [s of the reference host]: the planner stops after
            `planner.path_planning.MOTION_CHECKS_PER_S` motion checks per second of it (so a busy host plans the
            same path), or after 10 times it of wall time.
        margin_m: clearance beyond the robots' diameter and E_p that the part's footprint keeps [m].
        check_step_m: largest footprint displacement between two collision checks along a motion [m].
        attempts: plans made per request, the one with the least length + turning kept.
        correction_room: plan first with room for the robots to go around the part anywhere along the path
            (`planner.path_planning.correction_footprint`), so the tracker can correct heading and cross-track
            error wherever it must; fall back to the tight footprint (pushes only) when no such path exists.
    """

    planner: str = "rrtconnect"
    time_limit_s: float = 10.0
    margin_m: float = 0.05
    check_step_m: float = 0.03
    attempts: int = 6
    correction_room: bool = True


@dataclass(frozen=True)
class TrackingSpec:
    """The hybrid path tracker with primitives (docs/physics.md §5.2).

    Attributes:
        heading_tolerance_rad: θ_tol: a larger heading error is corrected by a rotation primitive [rad].
        lateral_tolerance_m: a larger cross-track error is corrected by a perpendicular push [m].
        min_push_m: pushes shorter than this are not worth a primitive [m].
        push_step_m: resolution of the search for the longest admissible push [m].
        stop_fraction: the goal counts as reached when the sensed error is below this share of the goal
            tolerance (the sensing error is the rest).
        max_primitives: a run gives up after this many primitives.
        goal_corrections: corrective pushes at the goal after which a pose within the goal tolerance less the
            sensing error (E_t, E_θ; never less than the `stop_fraction` share) counts as reached: a part whose
            turns move it (a pivot's COM moves 0.1 m per push) can circle the stop region and never enter it.
        envelope_samples: Monte Carlo rollouts behind each rotation primitive's reachable-set envelope
            (`planner.rotation_envelope`).
        heading_bias_pushes: aligning translations (both contacts on parallel edges) after which the robots
            are placed for the sensed heading less the tracker's heading bias those pushes measured
            (`estimator.heading_bias`); 0 places them for the sensed heading always.
    """

    heading_tolerance_rad: float = math.radians(6.0)
    lateral_tolerance_m: float = 0.05
    min_push_m: float = 0.03
    push_step_m: float = 0.05
    stop_fraction: float = 0.5
    max_primitives: int = 80
    goal_corrections: int = 8
    envelope_samples: int = 200
    heading_bias_pushes: int = 2


@dataclass(frozen=True)
class ContactSpec:
    """One robot's columns of Table I.

    Attributes:
        vertex: index of the start vertex of the edge the robot touches.
        s_m: arc length from that vertex to the contact point [m].
        v_m_s: robot speed [m/s].
        phi_rad: heading of the robot's straight line, CCW from the edge's inward normal [rad].
    """

    vertex: int
    s_m: float
    v_m_s: float
    phi_rad: float


@dataclass(frozen=True)
class PrimitiveSpec:
    """A robust motion primitive (one row of Table I).

    Attributes:
        name: ASCII name (`x+ y+ x- y- theta+ theta-` for Table I).
        kind: `translation` (both robots move in the same direction) or `rotation`.
        robots: Table I columns of robot 1 and robot 2.
        distance_m: default robot travel d for this primitive [m].
    """

    name: str
    kind: PrimitiveKind
    robots: tuple[ContactSpec, ContactSpec]
    distance_m: float


@dataclass(frozen=True)
class ObstacleSpec:
    """A static obstacle polygon [m; world frame]."""

    name: str
    vertices_m: tuple[Point, ...]


@dataclass(frozen=True)
class WorkspaceSpec:
    """The workspace rectangle [xmin, ymin, xmax, ymax] [m; world frame] and its obstacles."""

    bounds_m: tuple[float, float, float, float]
    obstacles: tuple[ObstacleSpec, ...] = ()


@dataclass(frozen=True)
class TaskSpec:
    """An assembly task: move the part from start to goal within the tube E_p.

    Attributes:
        start: start pose (x [m], y [m], theta [rad]) of the body frame in the world.
        goal: goal pose (x [m], y [m], theta [rad]).
        E_p_m: path tracking tolerance E_p [m].
        goal_tolerance_m: goal position tolerance [m].
        goal_tolerance_rad: goal heading tolerance [rad].
        approach_heading_rad: direction of the final straight push into the goal [rad; world], or None.
        approach_length_m: its length [m]: the planner plans to the staging pose this far before the goal.
    """

    start: tuple[float, float, float]
    goal: tuple[float, float, float]
    E_p_m: float
    goal_tolerance_m: float = 0.05
    goal_tolerance_rad: float = math.radians(5.0)
    approach_heading_rad: float | None = None
    approach_length_m: float = 0.0

    @property
    def staging(self) -> tuple[float, float, float]:
        """Where the final straight approach starts (the goal itself without an approach)."""
        if self.approach_heading_rad is None:
            return self.goal
        c, s = math.cos(self.approach_heading_rad), math.sin(self.approach_heading_rad)
        return (self.goal[0] - self.approach_length_m * c, self.goal[1] - self.approach_length_m * s, self.goal[2])


@dataclass(frozen=True)
class HardwareTrackerSpec:
    """The overhead tracker of a hardware cell (`tandem tracker`'s arguments).

    Attributes:
        system: motioncapture type (`vicon`, `optitrack`, `qualisys`, `vrpn`, `mock` …).
        host: tracker host name or address (keyword-only: it has a default, the required `bodies` follows).
        bodies: cell body (`part`, `r1`, `r2`) → the tracker's rigid-body name.
        options: further motioncapture settings (e.g. the mock's `rigid_bodies`).
    """

    system: str
    host: str = field(default="localhost", kw_only=True)
    bodies: tuple[tuple[str, str], ...]
    options: tuple[tuple[str, str], ...] = ()


@dataclass(frozen=True)
class HardwareSpec:
    """What `tandem run --backend hardware` needs to reach a real cell.

    Attributes:
        cell: cell name: the keys are `tandem/<cell>/…`, the tracker frames `tandem/<cell>/tracker/frame`.
        protocol: base protocol of the daemons started here (`create2`).
        ports: robot id → serial device, for daemons this machine starts; empty when they run on the robots.
        listen: Zenoh endpoints the coordinator's router listens on (the robots connect to one of them).
        tracker: the tracker bridge this machine starts; None when another machine publishes the frames.
        realtime: SCHED_FIFO priority of the daemons started here (`tandem daemon --realtime`); 0: the default
            scheduler.
    """

    cell: str = "lab"
    protocol: str = "create2"
    ports: tuple[tuple[str, str], ...] = ()
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    tracker: HardwareTrackerSpec | None = None
    realtime: int = 0


@dataclass(frozen=True)
class Scenario:
    """One cell: everything the mechanics, the robustness check and the planner need.

    `description` has a default, so it is keyword-only (the required sections follow it).
    """

    name: str
    description: str = field(default="", kw_only=True)
    part: PartSpec
    robot: RobotSpec
    friction: FrictionSpec
    errors: ErrorSpec
    supports: SupportSpec
    phi: PhiSpec
    sampling: SamplingSpec
    mechanics: MechanicsSpec
    bounds: BoundsSpec
    primitives: tuple[PrimitiveSpec, ...]
    base: BaseSpec = field(default_factory=BaseSpec)
    tracker: TrackerSpec = field(default_factory=TrackerSpec)
    sim_cell: SimCellSpec = field(default_factory=SimCellSpec)
    calibration: tuple[CalibrationSpec, ...] = ()
    control: ControlSpec = field(default_factory=ControlSpec)
    planning: PlanningSpec = field(default_factory=PlanningSpec)
    tracking: TrackingSpec = field(default_factory=TrackingSpec)
    workspace: WorkspaceSpec | None = None
    task: TaskSpec | None = None
    hardware: HardwareSpec | None = None
    source: str = field(default="", compare=False)

    @property
    def robot_ids(self) -> tuple[str, str]:
        """The team's robots, by name (`[robot] ids`; "r1", "r2" by default)."""
        return self.robot.ids

    @property
    def bodies(self) -> tuple[str, ...]:
        """Every tracked body: the part, then each robot."""
        return body_names(self.robot.ids)

    def calibration_of(self, body: str) -> CalibrationSpec:
        """What was calibrated of `body` (the nominal values where nothing was)."""
        for c in self.calibration:
            if c.body == body:
                return c
        return CalibrationSpec(body)

    def primitive(self, name: str) -> PrimitiveSpec:
        """The primitive called `name`.

        Raises:
            KeyError: no such primitive; the message lists the valid names.
        """
        for prim in self.primitives:
            if prim.name == name:
                return prim
        valid = " ".join(p.name for p in self.primitives) or "none (`tandem synthesize` makes them)"
        msg = f"unknown primitive {name!r} in scenario {self.name!r}; valid: {valid}"
        raise KeyError(msg)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict of the resolved scenario (for run manifests and `--json` output)."""
        return dataclasses.asdict(self)
