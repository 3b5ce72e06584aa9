"""Messages of the deployed runtime: body estimates, base status, e-stop, the task plan.

Times are integer nanoseconds of the clock named in each docstring: the cell clock is the tracker's (the sim
clock in simulation), so every process agrees on it without reading a wall clock.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, ClassVar


@dataclass(frozen=True)
class BodyState:
    """One body's filtered state.

    Attributes:
        name: body name (`part`, `r1`, `r2`).
        x_m, y_m: position [m; world].
        theta_rad: orientation, unwrapped [rad; CCW].
        vx_m_s, vy_m_s: velocity [m/s; world].
        omega_rad_s: spin [rad/s].
        age_s: age of the newest sample behind the estimate [s].
        stale: older than the staleness limit.
    """

    name: str
    x_m: float
    y_m: float
    theta_rad: float
    vx_m_s: float
    vy_m_s: float
    omega_rad_s: float
    age_s: float
    stale: bool


@dataclass(frozen=True)
class Estimate:
    """The coordinator's estimate of every body at one instant.

    Attributes:
        t_ns: query time [ns; cell clock].
        bodies: the bodies with an estimate (a body never seen is absent).
    """

    VERSION: ClassVar[int] = 1

    t_ns: int
    bodies: tuple[BodyState, ...]


class BaseState(StrEnum):
    """What a robot daemon is doing with its base."""

    STARTING = "starting"
    IDLE = "idle"
    FOLLOWING = "following"
    STOPPED = "stopped"
    DISCONNECTED = "disconnected"


@dataclass(frozen=True)
class BaseStatus:
    """A robot daemon's report, published at a few hertz and on every state change.

    Version 3 added `protocol`, so that replay quantises through the base that drove the robot; version 4
    `rejected`; version 5 the battery (`battery`, `charging`).

    Attributes:
        robot: robot id.
        t_ns: cell-clock time of the newest tracker frame seen [ns] (0 before the first).
        state: see `BaseState`.
        reason: why the base is stopped ("" otherwise).
        primitive: primitive of the active schedule ("" without one).
        left_mm, right_mm: wheel travel the base reported since the daemon started [mm].
        frames: sensor frames received from the base.
        checksum_errors: sensor frames rejected for a bad checksum.
        deadman_stops: zero-speed commands sent because no fresh command came in time.
        reconnects: serial reconnections.
        loop_ticks: control ticks timed since the daemon started.
        loop_p50_ms, loop_p99_ms, loop_max_ms: the daemon's own time per tick, from the tracker frame reaching
            it to the command's bytes written to the base [ms] (`tandem.cell.loop_stats`).
        loop_late: ticks whose own time exceeded the control period.
        protocol: the base protocol the daemon drives (`drivers.registry`, e.g. `create2`).
        rejected: what the daemon refused since it started: bus messages it could not decode (malformed,
            oversized, wrong type or version) and schedules that failed their check.
        battery: the base's charge over its capacity, 0…1, as of its newest sensor frame; −1 when its protocol
            reports none or no frame came yet.
        charging: the base's charging state in words ("" when it reports none).
        replays: tracker frames and schedules refused as already had (a replay or a duplicate of their source's
            session, `messages.freshness`); version 6, read as 0 from a version-5 status.
    """

    VERSION: ClassVar[int] = 6
    READS: ClassVar[tuple[int, ...]] = (5,)

    robot: str
    t_ns: int
    state: BaseState
    reason: str
    primitive: str
    left_mm: float
    right_mm: float
    frames: int
    checksum_errors: int
    deadman_stops: int
    reconnects: int
    loop_ticks: int
    loop_p50_ms: float
    loop_p99_ms: float
    loop_max_ms: float
    loop_late: int
    protocol: str = ""
    rejected: int = 0
    battery: float = -1.0
    charging: str = ""
    replays: int = 0


LOOP_FIELDS = ("loop_ticks", "loop_p50_ms", "loop_p99_ms", "loop_max_ms", "loop_late")
"""`BaseStatus`'s loop-timing fields; a report names each without its `loop_` prefix (`ticks`, `p99_ms` …)."""


def loop_figures(status: Mapping[str, Any]) -> dict[str, float]:
    """The loop-timing fields of a `BaseStatus` as a JSON object, named without `loop_` ({} when it has none)."""
    if not all(k in status for k in LOOP_FIELDS):
        return {}
    return {k.removeprefix("loop_"): status[k] for k in LOOP_FIELDS}


@dataclass(frozen=True)
class EStop:
    """Emergency stop: every base stops and stays stopped until the task is restarted.

    Attributes:
        t_ns: when [ns; cell clock, 0 when the sender has none].
        source: who pressed it (`coordinator`, `cli`, `r1` …).
        reason: why.
    """

    VERSION: ClassVar[int] = 1

    t_ns: int
    source: str
    reason: str


@dataclass(frozen=True)
class ClockProbe:
    """A question to every robot daemon for its host's clock (`tandem check`; answered with a `ClockEcho`).

    Attributes:
        seq: the asker's probe counter.
        sent_ns: the asker's wall clock when it sent the probe [ns since the Unix epoch].
    """

    VERSION: ClassVar[int] = 1

    seq: int
    sent_ns: int


@dataclass(frozen=True)
class ClockEcho:
    """A robot daemon's answer to a `ClockProbe`: its host's wall clock, read when the probe came.

    The asker takes the offset as `host_ns` less the middle of its send and receive times, within half the
    round trip (the NTP estimate, with the probe of the shortest round trip).

    Attributes:
        robot: the daemon's robot.
        seq: the probe's counter.
        sent_ns: the probe's `sent_ns`, echoed.
        host_ns: the daemon host's wall clock when the probe arrived [ns since the Unix epoch].
    """

    VERSION: ClassVar[int] = 1

    robot: str
    seq: int
    sent_ns: int
    host_ns: int


@dataclass(frozen=True)
class PlannedPush:
    """One primitive of the nominal plan.

    Attributes:
        primitive: ASCII name (`x+ y+ x- y- theta+ theta-`).
        distance_m: robot travel after contact [m].
        start: part pose the push starts from (x [m], y [m], θ [rad]).
    """

    primitive: str
    distance_m: float
    start: tuple[float, float, float]


@dataclass(frozen=True)
class Plan:
    """The part's planned path and the primitive plan (execution re-plans after each sense).

    Attributes:
        t_ns: when it was planned [ns; cell clock].
        scenario: scenario name.
        path: part poses along the planned path (x [m], y [m], θ [rad]).
        pushes: the nominal primitive plan.
        planning_time_s: wall time the path planner took [s].
    """

    VERSION: ClassVar[int] = 1

    t_ns: int
    scenario: str
    path: tuple[tuple[float, float, float], ...]
    pushes: tuple[PlannedPush, ...]
    planning_time_s: float


@dataclass(frozen=True)
class Liveliness:
    """A liveliness token appearing or vanishing, as the recorder saw it (Zenoh tokens carry no payload).

    Attributes:
        key: the token's key.
        alive: appeared (True) or vanished (False).
    """

    VERSION: ClassVar[int] = 1

    key: str
    alive: bool


@dataclass(frozen=True)
class SerialTraffic:
    """Bytes on a base's serial line.

    Attributes:
        robot: robot id.
        t_ns: when [ns; the daemon's monotonic clock].
        direction: `tx` (to the base) or `rx` (from it).
        data_hex: the bytes, hexadecimal.
    """

    VERSION: ClassVar[int] = 1

    robot: str
    t_ns: int
    direction: str
    data_hex: str


@dataclass(frozen=True)
class ContactForces:
    """The simulated robot–part contact forces of one control period (simulation only: nothing measures them on
    hardware).

    Attributes:
        t_ns: sim time [ns; cell clock].
        normal_N: normal force at robot 1's and robot 2's contact (0 when open) [N].
        tangential_N: friction force at each contact [N].
    """

    VERSION: ClassVar[int] = 1

    t_ns: int
    normal_N: tuple[float, float]
    tangential_N: tuple[float, float]
