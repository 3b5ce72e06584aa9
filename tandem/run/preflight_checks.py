"""`tandem check`'s verdicts: what the preflight observed of a cell, judged item by item (pure: no bus, no clock).

The shell (`tandem.run.preflight`) starts the cell's processes, watches the bus for a few seconds of cell time,
probes the daemons' clocks, presses the e-stop and hands what it saw here as `Observations`. Every check gives a
`CheckResult`: passed or not, the number behind it and what it was judged against. The limits (`CheckLimits`)
say why each one is what it is.
"""

from __future__ import annotations

import datetime
import itertools
import math
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from geometry.part import PartGeometry
from geometry.se2 import mean_pose
from geometry.units import NS
from messages.keys import PART_BODY, body_names
from messages.runtime import BaseState, BaseStatus
from messages.scenario import Scenario
from messages.stop_reason import StopReason
from planner.workspace import Footprint, WorkspaceChecker
from tandem.bus.certificates import CertificateValidity


@dataclass(frozen=True)
class CheckLimits:
    """What `tandem check` accepts.

    Attributes:
        rate_tolerance: the tracker's measured frame rate may differ this much from `tracker.rate_hz` (fraction):
            the daemons tick on every n-th frame, so a slower tracker slows the control loop by as much.
        body_seen_min: every body must be in this share of the frames at least (a body seen less is lost in
            the sensing windows; a real tracker at rest drops none).
        tracking_timeout_s: the longest gap between two frames (a daemon stops its base after this long without
            one) [s].
        battery_min: a base reporting less charge than this share of its capacity fails (a Create 2 at 20 %
            has well under an hour of pushing left, and its wheel speed sags under load first).
        clock_offset_max_s: a daemon host's wall clock may be this far off this machine's [s]: the control
            reads only the tracker's clock, but the logs of the hosts are merged by wall time and certificates
            are judged by it; NTP on a lab network keeps hosts within a few milliseconds.
        estop_max_s: the e-stop must be reported by every base within this [s].
        certificate_days_min: a certificate expiring within this many days fails.
        stillness_sigmas: a body at rest may wander this many E_t (E_θ) from its mean pose.
    """

    rate_tolerance: float = 0.1
    body_seen_min: float = 0.9
    tracking_timeout_s: float = 0.25
    battery_min: float = 0.2
    clock_offset_max_s: float = 0.05
    estop_max_s: float = 0.3
    certificate_days_min: int = 14
    stillness_sigmas: float = 2.0


@dataclass(frozen=True)
class SeenFrame:
    """One tracker frame as the preflight received it.

    Attributes:
        arrival_ns: when it arrived [ns; this machine's monotonic clock].
        t_ns: its capture time [ns; cell clock].
        seq: its sequence number.
        latency_ns: the source's own latency report (0: it cannot tell).
        bodies: body → (x [m], y [m], θ [rad]).
    """

    arrival_ns: int
    t_ns: int
    seq: int
    latency_ns: int
    bodies: Mapping[str, tuple[float, float, float]]


@dataclass(frozen=True)
class ClockSample:
    """One clock probe and its echo [ns since the Unix epoch].

    Attributes:
        sent_ns: this machine's wall clock when the probe left.
        received_ns: ... when the echo came back.
        host_ns: the daemon host's wall clock when the probe reached it.
    """

    sent_ns: int
    received_ns: int
    host_ns: int

    @property
    def round_trip_ns(self) -> int:
        """Out and back [ns]."""
        return self.received_ns - self.sent_ns

    @property
    def offset_ns(self) -> float:
        """The daemon host's clock less this machine's, within half the round trip [ns]."""
        return self.host_ns - 0.5 * (self.sent_ns + self.received_ns)


@dataclass(frozen=True)
class EStopSeen:
    """The e-stop test of one base.

    Attributes:
        tested: whether the e-stop was sent to it (a daemon running on its robot is not: its latched stop would
            outlast the check, and the run after it would find the base stopped).
        after_s: from the e-stop leaving to the base's stopped status arriving [s]; None when none came.
        reason: the stopped status's reason.
    """

    tested: bool
    after_s: float | None = None
    reason: str = ""


@dataclass
class Observations:
    """What the preflight saw of the cell.

    Attributes:
        window_s: cell time watched [s].
        frames: the tracker frames, in arrival order.
        statuses: each robot's statuses, in arrival order.
        digests: robot → "" when its daemon's scenario digest matched the coordinator's, else why not.
        clocks: robot → its clock probes.
        estops: robot → its e-stop test.
        credentials: what the bus's security rests on: `passwords` (made for this check), `certificates`, `open`.
        certificates: the certificates, with `certificates`.
        now: this machine's wall clock when the check ran (UTC).
    """

    window_s: float
    frames: list[SeenFrame] = field(default_factory=list)
    statuses: dict[str, list[BaseStatus]] = field(default_factory=dict)
    digests: dict[str, str] = field(default_factory=dict)
    clocks: dict[str, list[ClockSample]] = field(default_factory=dict)
    estops: dict[str, EStopSeen] = field(default_factory=dict)
    credentials: str = "passwords"
    certificates: list[CertificateValidity] = field(default_factory=list)
    now: datetime.datetime = field(default_factory=lambda: datetime.datetime.now(datetime.UTC))


@dataclass(frozen=True)
class CheckResult:
    """One line of the checklist.

    Attributes:
        name: what was checked (`tracker rate`, `base r1` …).
        ok: passed.
        value: the number behind it, in words (`99.8 Hz`).
        limit: what it was judged against (`100 Hz ± 10 %`).
        figures: the numbers, for `--json`.
    """

    name: str
    ok: bool
    value: str
    limit: str
    figures: Mapping[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The `--json` form."""
        return {"name": self.name, "ok": self.ok, "value": self.value, "limit": self.limit, **self.figures}


def evaluate(scenario: Scenario, seen: Observations, limits: CheckLimits) -> list[CheckResult]:
    """Every check of the preflight, in the checklist's order."""
    results = [
        tracker_rate(scenario, seen, limits),
        tracker_bodies(scenario, seen, limits),
        tracker_freshness(seen, limits),
        tracker_poses(scenario, seen, limits),
        tracker_latency(scenario, seen),
    ]
    for robot in scenario.robot_ids:
        results += [
            base_answers(robot, seen),
            base_battery(robot, seen, limits),
            scenario_digest(robot, seen),
            host_clock(robot, seen, limits),
            estop(robot, seen, limits),
        ]
    results.append(credentials(seen, limits))
    return results


def tracker_rate(scenario: Scenario, seen: Observations, limits: CheckLimits) -> CheckResult:
    """Frames per second of cell time, against `tracker.rate_hz`."""
    want = scenario.tracker.rate_hz
    limit = f"{want:g} Hz ± {100 * limits.rate_tolerance:g} %"
    frames = seen.frames
    if len(frames) < 2:
        return CheckResult("tracker rate", False, f"{len(frames)} frame(s) in {seen.window_s:.1f} s", limit)
    span_s = (frames[-1].t_ns - frames[0].t_ns) / NS
    rate = (len(frames) - 1) / span_s if span_s > 0.0 else math.inf
    ok = abs(rate - want) <= limits.rate_tolerance * want
    return CheckResult("tracker rate", ok, f"{rate:.1f} Hz over {len(frames)} frames", limit, {"rate_hz": rate})


def tracker_bodies(scenario: Scenario, seen: Observations, limits: CheckLimits) -> CheckResult:
    """Every body of the scenario in enough of the frames."""
    n = len(seen.frames)
    counts = {b: sum(1 for f in seen.frames if b in f.bodies) for b in body_names(scenario.robot_ids)}
    short = [b for b, c in counts.items() if n == 0 or c < limits.body_seen_min * n]
    value = ", ".join(f"{b} {c}/{n}" for b, c in counts.items())
    if short:
        value = f"{', '.join(short)} missing: {value}"
    limit = f"each in ≥ {100 * limits.body_seen_min:g} % of the frames"
    return CheckResult("tracker bodies", not short, value, limit, {"seen": counts, "frames": n})


def tracker_freshness(seen: Observations, limits: CheckLimits) -> CheckResult:
    """No gap between frames a daemon would stop for, and no frame that goes back (a replayed or restarted source)."""
    frames = seen.frames
    limit = f"gaps < {limits.tracking_timeout_s:g} s, sequence and stamps increasing"
    if len(frames) < 2:
        return CheckResult("tracker freshness", False, "no frames", limit)
    gap_s = max((b.arrival_ns - a.arrival_ns) / NS for a, b in itertools.pairwise(frames))
    back = sum(1 for a, b in itertools.pairwise(frames) if b.seq <= a.seq or b.t_ns <= a.t_ns)
    ok = gap_s < limits.tracking_timeout_s and back == 0
    value = f"longest gap {1e3 * gap_s:.0f} ms, {back} frame(s) out of order"
    return CheckResult("tracker freshness", ok, value, limit, {"gap_s": gap_s, "out_of_order": back})


def _poses(seen: Observations, body: str) -> np.ndarray:
    return np.array([f.bodies[body] for f in seen.frames if body in f.bodies], dtype=np.float64).reshape(-1, 3)


def tracker_poses(scenario: Scenario, seen: Observations, limits: CheckLimits) -> CheckResult:
    """Every body's poses finite, at rest, inside the workspace and clear of the obstacles."""
    e = scenario.errors
    still_m, still_rad = limits.stillness_sigmas * e.E_t_m, limits.stillness_sigmas * e.E_theta_rad
    rest = f"{1e3 * still_m:.0f} mm and {math.degrees(still_rad):.1f}°"
    limit = f"inside the workspace, clear of obstacles, within {rest} of rest"
    if scenario.workspace is None:
        return CheckResult("tracker poses", False, "the scenario has no [workspace] to check them in", limit)
    checker = WorkspaceChecker(scenario.workspace)
    part = PartGeometry.from_spec(scenario.part)
    problems: list[str] = []
    where: dict[str, list[float]] = {}
    for body in body_names(scenario.robot_ids):
        poses = _poses(seen, body)
        if not len(poses):
            continue  # tracker bodies says it
        if not np.all(np.isfinite(poses)):
            problems.append(f"{body} not finite")
            continue
        x, y, th = mean_pose(poses)
        where[body] = [x, y, th]
        wander_m = float(np.max(np.hypot(poses[:, 0] - x, poses[:, 1] - y)))
        wander_rad = float(np.max(np.abs(np.angle(np.exp(1j * (poses[:, 2] - th))))))
        if wander_m > still_m or wander_rad > still_rad:
            problems.append(f"{body} moving ({1e3 * wander_m:.0f} mm, {math.degrees(wander_rad):.1f}°)")
        pose = np.array([[x, y, th]])
        if body == PART_BODY:
            free = bool(checker.footprint_free(Footprint(part.vertices, part.circumradius_m), pose)[0])
        else:
            free = bool(checker.disks_free(pose[:, :2], scenario.robot.radius_m)[0])
        if not free:
            problems.append(f"{body} at ({x:.3f}, {y:.3f}) m outside the workspace or on an obstacle")
    if not where and not problems:
        problems.append("no poses to check")
    value = "; ".join(problems) if problems else ", ".join(f"{b} ({p[0]:.2f}, {p[1]:.2f})" for b, p in where.items())
    return CheckResult("tracker poses", not problems, value, limit, {"poses": where})


def push_speed_m_s(scenario: Scenario) -> float:
    """The fastest robot speed of the scenario's pushes [m/s]."""
    return max(c.v_m_s for p in scenario.primitives for c in p.robots)


def tracker_latency(scenario: Scenario, seen: Observations) -> CheckResult:
    """The tracker's latency and jitter against the sensing error the scenario assumes (E_t).

    A pose L old of a body moving at the push speed v is v·L behind it. The latency is what the source reports
    (capture to publish; a bridge stamping frames on arrival reports 0, and its camera-to-bridge latency is what
    `tandem calibrate` fits) plus the bus's one-way delay (half the shortest clock probe's round trip); the
    jitter is the spread of the source's latency and of the frame intervals on its own clock. The check:
    v·(L + 3·jitter) ≤ E_t.
    """
    v = push_speed_m_s(scenario)
    e_t = scenario.errors.E_t_m
    limit = f"{v:.2f} m/s × (latency + 3 jitter) ≤ E_t = {1e3 * e_t:.0f} mm"
    frames = seen.frames
    if len(frames) < 3:
        return CheckResult("tracker latency", False, "too few frames to measure", limit)
    source = [f.latency_ns / NS for f in frames]
    trips = [s.round_trip_ns / NS for samples in seen.clocks.values() for s in samples]
    bus_s = 0.5 * min(trips) if trips else 0.0
    latency_s = statistics.median(source) + bus_s
    period = 1.0 / scenario.tracker.rate_hz
    intervals = [(b.t_ns - a.t_ns) / NS - period for a, b in itertools.pairwise(frames)]
    jitter_s = max(statistics.pstdev(source), statistics.pstdev(intervals))
    lag_m = v * (latency_s + 3.0 * jitter_s)
    calibrated = {c.body: c.latency_s for c in scenario.calibration if c.body in scenario.robot_ids}
    value = f"latency {1e3 * latency_s:.1f} ms, jitter {1e3 * jitter_s:.1f} ms: lag {1e3 * lag_m:.1f} mm"
    if any(calibrated.values()):
        value += " (calibrated " + ", ".join(f"{b} {1e3 * t:.0f} ms" for b, t in calibrated.items()) + ")"
    figures = {"latency_s": latency_s, "jitter_s": jitter_s, "bus_s": bus_s, "lag_m": lag_m, "E_t_m": e_t}
    return CheckResult("tracker latency", lag_m <= e_t, value, limit, figures)


def _last(seen: Observations, robot: str) -> BaseStatus | None:
    statuses = seen.statuses.get(robot, [])
    return statuses[-1] if statuses else None


def _sensor_frames(seen: Observations, robot: str) -> int:
    """The sensor frames the base sent between its daemon's first and last status (0 without two)."""
    statuses = seen.statuses.get(robot, [])
    return statuses[-1].frames - statuses[0].frames if len(statuses) > 1 else 0


def base_answers(robot: str, seen: Observations) -> CheckResult:
    """The daemon reports, its base woke and streams sensor frames."""
    name, limit = f"base {robot}", "daemon reporting, base streaming sensor frames"
    statuses = seen.statuses.get(robot, [])
    if not statuses:
        return CheckResult(name, False, "no status from its daemon", limit)
    # A base that streams keeps counting its frames from report to report.
    frames = _sensor_frames(seen, robot)
    last = statuses[-1]
    problems = []
    if frames <= 0:
        problems.append(f"no sensor frame in {len(statuses)} reports (switched off, or no base on the port?)")
    if last.state is BaseState.DISCONNECTED:
        problems.append(f"disconnected: {last.reason}")
    value = "; ".join(problems) if problems else f"{frames} sensor frames, {last.protocol or 'unknown protocol'}"
    figures = {"sensor_frames": frames, "state": last.state.value, "protocol": last.protocol}
    return CheckResult(name, not problems, value, limit, figures)


def base_battery(robot: str, seen: Observations, limits: CheckLimits) -> CheckResult:
    """The base's charge, where its protocol reports one."""
    name, limit = f"battery {robot}", f"≥ {100 * limits.battery_min:g} % (where the protocol reports it)"
    last = _last(seen, robot)
    if last is None:
        return CheckResult(name, False, "no status from its daemon", limit)
    if last.frames <= 0:
        return CheckResult(name, False, "unknown: no sensor frame from the base", limit, {"battery": None})
    if last.battery < 0.0:
        # Not a failure of the cell: its protocol has no battery to report.
        return CheckResult(name, True, f"not reported by {last.protocol or 'the base'}", limit, {"battery": None})
    ok = last.battery >= limits.battery_min
    value = f"{100 * last.battery:.0f} %" + (f", {last.charging}" if last.charging else "")
    return CheckResult(name, ok, value, limit, {"battery": last.battery, "charging": last.charging})


def scenario_digest(robot: str, seen: Observations) -> CheckResult:
    """The daemon runs the coordinator's scenario (it said so with its liveliness token)."""
    name, limit = f"scenario {robot}", "its daemon's scenario digest matches this one"
    if robot not in seen.digests:
        return CheckResult(name, False, "its daemon never answered the scenario digest", limit)
    why = seen.digests[robot]
    return CheckResult(name, not why, why or "matches", limit)


def host_clock(robot: str, seen: Observations, limits: CheckLimits) -> CheckResult:
    """The daemon host's wall clock against this machine's, from the probe with the shortest round trip."""
    name, limit = f"clock {robot}", f"|offset| ≤ {1e3 * limits.clock_offset_max_s:g} ms"
    samples = seen.clocks.get(robot, [])
    if not samples:
        return CheckResult(name, False, "no answer to the clock probes", limit)
    best = min(samples, key=lambda s: s.round_trip_ns)
    offset_s, within_s = best.offset_ns / NS, 0.5 * best.round_trip_ns / NS
    ok = abs(offset_s) + within_s <= limits.clock_offset_max_s
    value = f"{1e3 * offset_s:+.1f} ms ± {1e3 * within_s:.1f} ms ({len(samples)} probes)"
    return CheckResult(name, ok, value, limit, {"offset_s": offset_s, "uncertainty_s": within_s})


def estop(robot: str, seen: Observations, limits: CheckLimits) -> CheckResult:
    """The operator's e-stop stopped the base, reported within the limit."""
    name, limit = f"e-stop {robot}", f"stopped, reported within {1e3 * limits.estop_max_s:.0f} ms"
    test = seen.estops.get(robot)
    if test is None or not test.tested:
        return CheckResult(name, True, "not tested: its daemon runs on the robot", limit, {"tested": False})
    if test.after_s is None:
        return CheckResult(name, False, "no stopped status came", limit, {"tested": True})
    problems = []
    if test.after_s > limits.estop_max_s:
        problems.append(f"reported after {1e3 * test.after_s:.0f} ms")
    if _sensor_frames(seen, robot) <= 0:  # a daemon can only report a stop it could command
        problems.append("its base sends no sensor frames: the stop cannot be confirmed")
    if not test.reason.startswith(StopReason.ESTOP.value):
        problems.append(f"stopped for another reason: {test.reason}")
    value = "; ".join(problems) if problems else f"stopped in {1e3 * test.after_s:.0f} ms"
    return CheckResult(name, not problems, value, limit, {"tested": True, "after_s": test.after_s})


def credentials(seen: Observations, limits: CheckLimits) -> CheckResult:
    """What the bus's security rests on: valid certificates not near their expiry, or passwords made now."""
    name = "credentials"
    limit = f"certificates valid for ≥ {limits.certificate_days_min} more days"
    if seen.credentials == "passwords":
        return CheckResult(name, True, "per-run passwords, made for this check", limit, {"kind": "passwords"})
    if seen.credentials == "open":
        return CheckResult(name, True, "none: an open bus (--insecure)", limit, {"kind": "open"})
    # Grouped by what is wrong: `tandem keys` makes every certificate of a cell at once, so they expire together.
    wrong: dict[str, list[str]] = {}
    soonest: float | None = None
    for cert in seen.certificates:
        days = (cert.not_after - seen.now).total_seconds() / 86400.0
        soonest = days if soonest is None else min(soonest, days)
        if cert.not_before > seen.now:
            why = f"not valid before {cert.not_before:%Y-%m-%d %H:%M} UTC"
        elif days < 0:
            why = f"expired on {cert.not_after:%Y-%m-%d}"
        elif days < limits.certificate_days_min:
            why = f"expire in {days:.0f} days ({cert.not_after:%Y-%m-%d})"
        else:
            continue
        wrong.setdefault(why, []).append(cert.path.name)
    problems = [f"{', '.join(names)}: {why}" for why, names in wrong.items()]
    if not seen.certificates:
        problems.append("no certificates")
    value = "; ".join(problems) if problems else f"{len(seen.certificates)} valid, {soonest:.0f} days left"
    return CheckResult(name, not problems, value, limit, {"kind": "certificates", "days_left": soonest})


def summary_json(results: Sequence[CheckResult]) -> dict[str, Any]:
    """`tandem check --json`'s object."""
    return {
        "ok": all(r.ok for r in results),
        "failed": [r.name for r in results if not r.ok],
        "checks": [r.to_json() for r in results],
    }
