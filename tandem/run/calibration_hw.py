"""`tandem calibrate --backend hardware`: the calibration drives on a real cell.

This process hosts the cell's router (secured as a run's: `--keys DIR` certificates, or `--insecure`, or per-run
passwords for the processes it starts) and starts the tracker bridge of `[hardware.tracker]` (without one, another
machine publishes the frames). Then:

- `drive_base`: it opens the robot's base itself, on its port of `[hardware].ports` (no daemon: the pattern is
  open-loop wheel speeds), and holds each piece of the pattern at the control rate, the driver's quantised
  speeds and the base's tracked poses stamped on one clock, homing the base on the tracked poses between pieces.
  The base is stopped if it leaves its free disk, if the tracker loses it, and on every way out;
- `sight_part_on_bus`: it averages the tracker's poses of the part, lying where the user says;
- `measure_skew`: it starts the robots' daemons as a run does and gives them one common start, and times each
  robot's onset from the tracker (what E_d bounds).

The recordings are fitted as the simulated cell's are (`estimator.base_calibration`).
"""

from __future__ import annotations

import functools
import math
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drivers.base import DifferentialBase
from drivers.registry import base_class
from estimator.base_calibration import HOME, Recording, Segment, home_segments
from estimator.cell_estimator import CellEstimator, filter_limits, marker_offsets
from geometry.se2 import mean_pose
from geometry.units import NS
from messages.control import WheelCommand
from messages.keys import OPERATOR, PART_BODY, TRACKER, CellKeys
from messages.runtime import EStop
from messages.scenario import Scenario
from messages.tracker import TrackerFrame
from tandem.bus.session import Bus
from tandem.lockstep.tracking_check import StartSkew, skew_from_tracks, skew_schedules
from tandem.run.hardware import HARDWARE_TRACKING_TIMEOUT_S, HardwareBackend, hardware_cell, tracker_command
from tandem.run.host import Children, hosted_bus, standing_in_for_the_coordinator

FIRST_POSE_TIMEOUT_S = 10.0
"""How long to wait for the tracker's first pose of the body [s of wall]."""


class CalibrationAbortedError(RuntimeError):
    """The drive was stopped before its end (the base left its free disk, the tracker lost it)."""


class PoseLog:
    """One body's tracked poses as they arrive, stamped on the drive's clock (thread-safe)."""

    def __init__(self, body: str, clock: Callable[[], float]) -> None:
        self.body, self.clock = body, clock
        self._lock = threading.Lock()
        self.times: list[float] = []
        self.poses: list[tuple[float, float, float]] = []
        self._first = threading.Event()

    def on_frame(self, frame: TrackerFrame) -> None:
        """Keep the body's pose of `frame`, if it has one."""
        pose = frame.get(self.body)
        if pose is None:
            return
        now = self.clock()
        with self._lock:
            self.times.append(now)
            self.poses.append((pose.x_m, pose.y_m, pose.theta_rad))
        self._first.set()

    def wait_first(self, timeout_s: float) -> bool:
        """Whether a pose came within `timeout_s` of wall time."""
        return self._first.wait(timeout_s)

    def newest(self) -> tuple[float, tuple[float, float, float]] | None:
        """The newest (arrival time, pose), or None before the first."""
        with self._lock:
            return (self.times[-1], self.poses[-1]) if self.times else None

    def snapshot(self) -> tuple[list[float], list[tuple[float, float, float]]]:
        """Every arrival time and pose so far."""
        with self._lock:
            return list(self.times), list(self.poses)


@contextmanager
def hardware_bus(
    scenario: Scenario,
    keys_dir: Path | None,
    insecure: bool,
    on_bus: Callable[[Bus, CellKeys], None] | None = None,
) -> Iterator[tuple[Bus, CellKeys]]:
    """The cell's router with its security and the tracker bridge of `[hardware.tracker]`, for a calibration.

    `on_bus` is called with the router's session once it runs (a test publishes its tracker's frames there).

    Raises:
        ValueError: the scenario has no `[hardware]` section.
        SecurityError: the bus cannot be secured as asked.
    """
    hw, keys, plan = hardware_cell(scenario, keys_dir, insecure)
    children = Children(plan.child_env, plan.child_secret)
    with hosted_bus(plan) as (bus, connect):
        try:
            if hw.tracker is not None:
                children.start("tracker", tracker_command(hw, connect), TRACKER, infrastructure=True)
            if on_bus is not None:
                on_bus(bus, keys)
            yield bus, keys
        finally:
            children.stop()


@dataclass(frozen=True)
class HardwareDrive:
    """A calibration drive on a real base.

    Attributes:
        recording: the commands sent and the tracked poses, on one clock.
        farthest_m: the farthest the tracked marker got from where it started [m].
    """

    recording: Recording
    farthest_m: float


def drive_base(
    scenario: Scenario,
    robot: str,
    pattern: Sequence[Segment],
    bus: Bus,
    keys: CellKeys,
    free_radius_m: float,
    open_driver: Callable[[str], DifferentialBase] | None = None,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    tracking_timeout_s: float = HARDWARE_TRACKING_TIMEOUT_S,
    progress: Callable[[int, int], None] | None = None,
) -> HardwareDrive:
    """Drive `robot`'s base through `pattern` on its `[hardware].ports` port while recording its tracked poses.

    Args:
        scenario: the cell's scenario (its `[hardware]` names the port and the protocol).
        robot: the robot to drive.
        pattern: the calibration pattern (`calibration_pattern`).
        bus: a session receiving the cell's tracker frames.
        keys: the cell's keys.
        free_radius_m: the base is stopped (and the drive aborted) when its marker gets farther than this from
            where it started, less the robot's radius.
        open_driver: opens the base on a port (default: the scenario's protocol, `for_port`).
        clock, sleep: the drive's clock [s] and its sleep (a test runs them faster than real time).
        tracking_timeout_s: no pose of the robot for this long stops the drive, as it stops a daemon [s].
        progress: called with (pieces driven, pieces in all) after each piece of the pattern.

    Raises:
        ValueError: `robot` has no port in `[hardware].ports`.
        CalibrationAbortedError: no pose of the robot came, the tracker lost it, or it left its free disk.
    """
    hw = scenario.hardware
    assert hw is not None
    ports = dict(hw.ports)
    if robot not in ports:
        msg = (
            f"robot {robot!r} has no serial port in [hardware].ports ({', '.join(ports) or 'none'}): calibrate it "
            "on the machine its base is plugged into, with the port in that machine's scenario"
        )
        raise ValueError(msg)
    opener = open_driver or (lambda port: base_class(hw.protocol).for_port(port))
    log = PoseLog(robot, clock)
    bus.subscribe(keys.tracker_frame, TrackerFrame, lambda _k, f: log.on_frame(f))
    if not log.wait_first(FIRST_POSE_TIMEOUT_S):
        msg = f"the tracker sent no pose of {robot} in {FIRST_POSE_TIMEOUT_S:g} s (is it in [hardware.tracker].bodies?)"
        raise CalibrationAbortedError(msg)
    first = log.newest()
    assert first is not None
    start = first[1]
    reach_m = free_radius_m - scenario.robot.radius_m
    period = 1.0 / scenario.control.rate_hz
    sent_t: list[float] = []
    sent: list[tuple[float, float]] = []
    farthest = 0.0
    driver = opener(ports[robot])

    def hold(segment: Segment) -> None:
        nonlocal farthest
        due = clock()
        for _ in range(max(1, round(segment.duration_s / period))):
            left, right = driver.drive(segment.left_m_s, segment.right_m_s)
            sent_t.append(clock())
            sent.append((left, right))
            driver.poll()
            newest = log.newest()
            assert newest is not None
            at, (x, y, _th) = newest
            farthest = max(farthest, math.hypot(x - start[0], y - start[1]))
            if farthest > reach_m:
                msg = f"{robot} left its free disk: {farthest:.2f} m from its start (limit {reach_m:.2f} m)"
                raise CalibrationAbortedError(msg)
            if clock() - at > tracking_timeout_s:
                msg = f"the tracker lost {robot}: no pose for {clock() - at:.2f} s"
                raise CalibrationAbortedError(msg)
            due += period
            sleep(max(0.0, due - clock()))

    driver.wake()
    try:
        for done, segment in enumerate(pattern, 1):
            if segment is not HOME:
                hold(segment)
            else:
                newest = log.newest()
                assert newest is not None
                for seg in home_segments(newest[1], start, scenario.base.wheel_base_m):
                    hold(seg)
            if progress is not None:
                progress(done, len(pattern))
        hold(Segment(0.0, 0.0, period, "stop"))
    finally:
        driver.close()  # stops the base, whatever happened
    times, poses = log.snapshot()
    keep = [i for i, t in enumerate(times) if t >= sent_t[0]]
    rec = Recording(
        command_t_s=np.array(sent_t) - sent_t[0],
        commands=np.array(sent),
        pose_t_s=np.array([times[i] for i in keep]) - sent_t[0],
        poses=np.array([poses[i] for i in keep]),
    )
    return HardwareDrive(rec, farthest)


def sight_part_on_bus(bus: Bus, keys: CellKeys, seconds: float = 2.0) -> tuple[tuple[float, float, float], int]:
    """The mean of the tracker's poses of the part's marker over `seconds` (circular mean of θ), and their number.

    Raises:
        CalibrationAbortedError: the tracker sent no pose of the part.
    """
    log = PoseLog(PART_BODY, time.monotonic)
    bus.subscribe(keys.tracker_frame, TrackerFrame, lambda _k, f: log.on_frame(f))
    if not log.wait_first(FIRST_POSE_TIMEOUT_S):
        msg = (
            f"the tracker sent no pose of the part in {FIRST_POSE_TIMEOUT_S:g} s (is it in [hardware.tracker].bodies?)"
        )
        raise CalibrationAbortedError(msg)
    time.sleep(seconds)
    _times, poses = log.snapshot()
    return mean_pose(np.array(poses)), len(poses)


@dataclass(frozen=True)
class HardwareSkew:
    """The start skew of a real cell.

    Attributes:
        skew: the onsets fitted to the tracker's poses, their skew and the lead it gives.
        command_onsets_s: per robot, when its daemon sent its first moving command of the common start, from
            the commands the daemon reports [s after the motion was due; cell clock]; None when none came.
    """

    skew: StartSkew
    command_onsets_s: dict[str, float | None]


def measure_skew(
    scenario: Scenario,
    scenario_path: Path,
    overrides: Sequence[str],
    keys_dir: Path | None,
    insecure: bool,
    on_bus: Callable[[Bus, CellKeys], None] | None = None,
    speed_m_s: float = 0.1,
    hold_s: float = 1.0,
    watch_s: float = 1.5,
    start_timeout_s: float = 60.0,
) -> HardwareSkew:
    """The cell's start skew: both robots' daemons, as a run starts them, get one common start and drive a short
    straight ahead from where they stand; each onset is fitted to the tracker's poses (cell clock), and each
    daemon's first moving command is timed from the commands it reports.

    This process serves the scenario's digest and the coordinator's token, as a run's coordinator, so the
    daemons take the schedules; it watches `watch_s` of motion after the common start, then e-stops both.
    Each robot needs about `speed_m_s × watch_s` + 0.1 m free ahead of it.

    Raises:
        ValueError: the scenario has no `[hardware]` section.
        SecurityError: the bus cannot be secured as asked.
        CalibrationAbortedError: a daemon never confirmed the scenario, or the tracker lost a robot.
    """
    robots = scenario.robot_ids
    _hw, keys, plan = hardware_cell(scenario, keys_dir, insecure)
    estimator = CellEstimator(robots, filter_limits(scenario), marker_offsets(scenario))
    cond = threading.Condition()
    newest_t = [0]
    alive: set[str] = set()
    tracks: dict[str, list[tuple[int, float, float]]] = {r: [] for r in robots}
    first_move: dict[str, int] = {}
    common_t0 = [-1]

    def on_command(rid: str, _key: str, cmd: WheelCommand) -> None:
        moving = cmd.left_m_s != 0.0 or cmd.right_m_s != 0.0
        with cond:
            if moving and cmd.schedule_t0_ns == common_t0[0] and rid not in first_move:
                first_move[rid] = cmd.t_ns

    def on_frame(frame: TrackerFrame) -> None:
        with cond:
            estimator.update(frame)
            newest_t[0] = max(newest_t[0], frame.t_ns)
            for rid in robots:
                pose = estimator.newest_pose(rid, frame.t_ns)
                if pose is not None and frame.get(rid) is not None:
                    tracks[rid].append((frame.t_ns, pose[0], pose[1]))
            cond.notify_all()

    def on_token(rid: str, _key: str, alive_now: bool) -> None:
        with cond:
            if alive_now:
                alive.add(rid)
            cond.notify_all()

    def wait(ready: Callable[[], bool], timeout_s: float) -> bool:
        with cond:
            return cond.wait_for(ready, timeout_s)

    with standing_in_for_the_coordinator(scenario, keys, plan) as (bus, connect, children):
        bus.subscribe(keys.tracker_frame, TrackerFrame, lambda _k, f: on_frame(f))
        for rid in robots:
            bus.watch_liveliness(keys.robot(rid, "alive"), functools.partial(on_token, rid))
            bus.subscribe(keys.robot(rid, "cmd"), WheelCommand, functools.partial(on_command, rid))
        try:
            HardwareBackend(scenario, scenario_path, overrides, "warning").start(children, connect)
            if on_bus is not None:
                on_bus(bus, keys)
            if not wait(lambda: alive >= set(robots), start_timeout_s):
                missing = ", ".join(sorted(set(robots) - alive))
                msg = f"the daemon of {missing} never confirmed the scenario in {start_timeout_s:g} s"
                raise CalibrationAbortedError(msg)
            if not wait(lambda: all(tracks[r] for r in robots), FIRST_POSE_TIMEOUT_S):
                msg = f"the tracker sent no pose of {' and '.join(r for r in robots if not tracks[r])}"
                raise CalibrationAbortedError(msg)
            with cond:
                t_now = newest_t[0]
                starts = []
                for rid in robots:
                    pose = estimator.newest_pose(rid, t_now)
                    assert pose is not None
                    starts.append((pose[0], pose[1], pose[2]))
            t0 = t_now + round(1.0 * NS)  # time for both schedules to arrive
            with cond:
                common_t0[0] = t0
            for schedule in skew_schedules(scenario, tuple(starts), t0, speed_m_s, hold_s):
                bus.publish(keys.robot(schedule.robot, "schedule"), schedule)
            end = t0 + round((hold_s + watch_s) * NS)
            if not wait(lambda: newest_t[0] >= end, 5.0 + 2.0 * (hold_s + watch_s)):
                msg = "the tracker stopped before the motion was watched"
                raise CalibrationAbortedError(msg)
        finally:
            # Both bases stop before their daemons go (the way out stops the children).
            bus.publish(keys.estop_from(OPERATOR), EStop(0, OPERATOR, "tandem calibrate --skew: measured"))
            time.sleep(0.2)
    along: list[list[tuple[float, float]]] = []
    for rid, (x0, y0, th0) in zip(robots, starts, strict=True):
        c, s = math.cos(th0), math.sin(th0)
        along.append([((t - t0) / NS, (x - x0) * c + (y - y0) * s) for t, x, y in tracks[rid] if t <= end])
    try:
        skew = skew_from_tracks(tuple(along), scenario.control.accel_m_s2, speed_m_s, hold_s)
    except ValueError as err:
        raise CalibrationAbortedError(str(err)) from err
    due = t0 + round(hold_s * NS)
    commands = {rid: (first_move[rid] - due) / NS if rid in first_move else None for rid in robots}
    return HardwareSkew(skew, commands)
