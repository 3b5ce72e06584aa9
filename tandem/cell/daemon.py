"""The on-robot daemon: tracker frames and schedules in, wheel commands to the base out.

Control ticks are driven by the tracker frames (the frames whose sequence number is a multiple of
tracker_rate / control_rate, on the frames' cell-clock time), so the same schedule gives the same commands in
real time, in a faster-than-real-time sim and in replay, and a command leaves a few hundred microseconds after the
frame that caused it. A watchdog thread on the monotonic clock covers what frames cannot: when frames stop (stale
tracking) the base is stopped; the driver's dead-man sends zero when no command came in time; a lost serial port
is reopened with back-off.

A simulated cell's clock is held by the coordinator (`tandem.cell.sim_clock`) and slows down when its host is
busy; the daemon hears the grants, and then its timeouts follow the cell clock: the dead-man counts cell time
since the last command, and frames are not missed while the cell is held (its time used up), only while it may
run. A slowed or held simulated clock then stops no base that its world does not stop too.

One configuration everywhere: the daemon accepts no schedule (its base stays at zero) until the coordinator's
scenario digest matches its own, and declares its liveliness token only then, so the coordinator, which waits
for both robots' tokens, never starts a task with a daemon that runs another scenario. A mismatch latches a
stop, is an event, and ends the daemon through `on_fatal`.

Every state change is an `Event` on `tandem/<cell>/events/<robot>`; the status goes out on every change and at 2 Hz.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from drivers.base import DifferentialBase, LinkState
from estimator.cell_estimator import CellEstimator, filter_limits, marker_offsets
from executor.robot_controller import RobotController, follower_gains
from executor.schedule_check import schedule_problems
from geometry.units import NS
from messages.codec import Versioned
from messages.control import Event, Schedule, WheelCommand
from messages.freshness import Freshness
from messages.keys import CellKeys
from messages.runtime import BaseState, BaseStatus, ClockEcho, ClockProbe, EStop, SerialTraffic
from messages.scenario import Scenario
from messages.scenario_digest import SHORT, ScenarioDigest
from messages.stop_reason import StopReason, estop_reason
from messages.tracker import TrackerFrame
from tandem.bus.config_digest import DigestCheck, DigestState, watch_scenario_digest
from tandem.bus.session import Bus
from tandem.cell.loop_stats import LoopStats
from tandem.cell.sim_clock import CLOCK_KIND, clock_key

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DaemonSettings:
    """Limits of the daemon's watchdog.

    Attributes:
        tracking_timeout_s: no tracker frame for this long (wall clock) stops the base [s].
        sensor_timeout_s: no sensor frame from the base for this long, its port still open (a base powered off
            or dropped to Passive), is a fault: the base is stopped, latched, and the cell stops as a team [s].
        status_period_s: status publication period [s].
        watchdog_period_s: watchdog thread period [s].
    """

    tracking_timeout_s: float = 0.25
    status_period_s: float = 0.5
    watchdog_period_s: float = 0.02
    sensor_timeout_s: float = 0.5


class RobotDaemon:
    """One robot's runtime: controller, driver and bus, glued by a lock."""

    def __init__(
        self,
        scenario: Scenario,
        robot: str,
        partner: str,
        driver: DifferentialBase,
        bus: Bus,
        keys: CellKeys,
        settings: DaemonSettings | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
        on_fatal: Callable[[str], None] | None = None,
        wall_clock: Callable[[], int] = time.time_ns,
    ) -> None:
        """A daemon for `robot` driving `driver`; nothing happens before `start()`.

        Args:
            scenario: this daemon's resolved scenario (checked against the coordinator's digest).
            robot: this robot's id.
            partner: the other robot's id (its loss during a primitive is a team stop).
            driver: the base, not woken yet.
            bus: the session.
            keys: the cell's keys.
            settings: watchdog limits.
            clock: the monotonic clock [ns].
            on_fatal: called (from a Zenoh thread) with the error when the daemon must end: a scenario mismatch.
            wall_clock: the host's wall clock [ns since the Unix epoch], what a `ClockProbe` is answered with
                (nothing of the control reads it: the loop runs on the tracker frames' cell clock).
        """
        self.robot = robot
        self.partner = partner
        self.driver = driver
        self.bus = bus
        self.keys = keys
        self.settings = settings or DaemonSettings()
        self.clock = clock
        self.wall_clock = wall_clock
        self.scenario = scenario
        self.on_fatal = on_fatal
        self.tick_faults = 0  # control ticks that raised (each stopped the base)
        self.schedules_rejected = 0  # schedules refused on arrival (wrong robot, stale, failed the check)
        self.digest = DigestCheck(scenario, f"daemon {robot}")
        self._token_due = False  # the digest matched: the watchdog declares the liveliness token
        self._token_declared = False
        self.controller = RobotController(robot, follower_gains(scenario, robot))
        self.estimator = CellEstimator((robot,), filter_limits(scenario), marker_offsets(scenario))
        # Control ticks on every `decimation`-th frame, counted by the source's sequence number: frame stamps
        # jitter (a late frame, then an early one), and a time grid lost ticks to it (7 % at 100 Hz).
        self.decimation = max(1, round(scenario.tracker.rate_hz / scenario.control.rate_hz))
        self.loop = LoopStats(round(NS / scenario.control.rate_hz))
        self._lock = threading.RLock()
        # Messages are published after the lock is released: publishing from under it could deadlock with
        # Zenoh's own threads, which deliver our callbacks (seen: a daemon frozen until SIGKILL).
        self._outbox: list[tuple[str, Versioned]] = []
        self._depth = 0
        self._locker = _Locked(self)
        self._next_seq: int | None = None
        # Frames and schedules already had (replayed or duplicated on their source's session) are refused.
        self.frame_freshness = Freshness()
        self.schedule_freshness = Freshness()
        self._cell_t_ns = 0
        self._held_clock = False  # a coordinator grants this cell its time (a simulated cell): timeouts follow it
        self._granted_ns = 0
        self._sent_wall = 0  # when the last command went to the base [ns; `clock`] ...
        self._sent_cell_ns = 0  # ... and the cell time then
        self._last_frame_wall: int | None = None
        self._tracking_lost = False
        self._sensor_frames = 0  # the driver's frame count when the watchdog last looked
        self._last_sensor_wall: int | None = None  # when that count last grew (None before the first frame)
        self._base_silent = False
        self._coordinator_seen = False
        self.state = BaseState.STARTING
        self.reason = ""
        self.ticks = 0
        self.missed_ticks = 0
        self.last_command: WheelCommand | None = None
        self.odometry_mm = (0.0, 0.0)
        self._stop = threading.Event()
        self._watchdog: threading.Thread | None = None
        self._last_status_wall = 0

    def _locked(self) -> _Locked:
        """The daemon's lock; leaving its outermost hold publishes what was queued under it."""
        return self._locker

    def _flush_outbox(self, out: list[tuple[str, Versioned]]) -> None:
        for key, message in out:
            self.bus.publish(key, message)

    # -- wiring ------------------------------------------------------------------------------------------

    @property
    def waiting_reason(self) -> str:
        """The status reason while no matching scenario digest has come."""
        return f"waiting for the coordinator's scenario digest on {self.keys.scenario}"

    def start(self) -> None:
        """Wake the base, subscribe, ask for the scenario digest, start the watchdog.

        The liveliness token is declared once the digest matches (`on_scenario_digest`).
        """
        with self._locked():
            self.driver.wake()
            self._check_wheel_limit()
        k = self.keys
        self.bus.subscribe(k.tracker_frame, TrackerFrame, lambda _k, f: self.on_frame(f))
        self.bus.subscribe(k.robot(self.robot, "schedule"), Schedule, lambda _k, s: self.on_schedule(s))
        self.bus.subscribe(k.estop, EStop, lambda key, e: self.on_estop(e, CellKeys.estop_identity(key)))
        self.bus.subscribe(k.clock_probe, ClockProbe, lambda _k, p: self.on_clock_probe(p))
        self.bus.watch_liveliness(k.coordinator_alive, lambda _k, alive: self.on_coordinator(alive))
        self.bus.subscribe(clock_key(k), Event, lambda _k, e: self.on_clock(e))
        self.bus.watch_liveliness(k.robot(self.partner, "alive"), lambda _k, alive: self.on_partner(alive))
        with self._locked():
            if self.digest.state is DigestState.PENDING:
                self._set_state(BaseState.STARTING, self.waiting_reason)
        self._watchdog = threading.Thread(target=self._watch, name=f"watchdog-{self.robot}", daemon=True)
        self._watchdog.start()
        watch_scenario_digest(self.bus, k, self.on_scenario_digest)

    def _check_wheel_limit(self) -> None:
        # The follower saturates at the scenario's limit; a base that clamps lower bends every curve it drives.
        base_max = self.driver.wheel_limits().max_speed_m_s
        wanted = self.scenario.base.wheel_speed_max_m_s
        if wanted > base_max:
            self._event(
                "wheel_limit",
                f"the scenario's wheel speed limit {wanted:.3f} m/s exceeds the {self.driver.PROTOCOL} base's"
                f" {base_max:.3f} m/s: faster commands are clamped",
            )

    def close(self) -> None:
        """Stop the base and the watchdog (the driver is closed by its owner)."""
        self._stop.set()
        if self._watchdog is not None:
            self._watchdog.join(timeout=2.0)
        with self._locked():
            self._send(0.0, 0.0)
            self.driver.stop()

    # -- inputs ------------------------------------------------------------------------------------------

    def on_frame(self, frame: TrackerFrame) -> None:
        """A tracker frame: update the estimate, and tick when the control period has come."""
        with self._locked():
            if not self.frame_freshness.accept(frame.session, frame.seq):
                self._refused_replay("tracker frame", frame.session, frame.seq)
                return
            received = self._last_frame_wall = self.clock()
            # Only this robot's body has a filter here (the others were skipped by name): feed just that one.
            robot = self.robot
            mine = [(b.name, b.x_m, b.y_m, b.theta_rad) for b in frame.bodies if b.name == robot]
            if mine:
                self._events(self.estimator.update_samples(frame.t_ns, mine))
            self._cell_t_ns = max(self._cell_t_ns, frame.t_ns)
            if self._tracking_lost and mine:
                self._tracking_lost = False
                self._event("tracking", "tracker frames resumed")
            # Ticks on the frames whose number is a multiple of the decimation: the same frames whichever came first
            # (a simulated cell's last frame of each control period, as the lockstep ticks); a source that
            # restarted its count starts over.
            if self._next_seq is None or frame.seq < self._next_seq - self.decimation:
                self._next_seq = -(-frame.seq // self.decimation) * self.decimation
            if frame.seq < self._next_seq:
                return
            skipped = (frame.seq - self._next_seq) // self.decimation  # frames lost on the way
            self.missed_ticks += skipped
            self._next_seq += (skipped + 1) * self.decimation
            try:
                self._tick(frame.t_ns, frame.seq)
            except Exception as err:  # a fault in a tick stops the base; it must not throw on every frame
                self._tick_fault(err)
            self.loop.add(self.clock() - received)

    def on_clock(self, event: Event) -> None:
        """The coordinator granted the (simulated) cell time up to `event.t_ns`: timeouts follow the cell clock."""
        if event.kind != CLOCK_KIND:
            return
        with self._locked():
            if not self._held_clock:
                self._held_clock = True
                _log.info("%s: the cell clock is held by the coordinator: timeouts follow it", self.robot)
            if event.t_ns > self._granted_ns:
                self._granted_ns = event.t_ns
                if self._last_frame_wall is not None:
                    self._last_frame_wall = max(self._last_frame_wall, self.clock())  # silence counts from here

    def on_clock_probe(self, probe: ClockProbe) -> None:
        """Answer a clock probe with this host's wall clock, read now (not under the lock: it must not wait)."""
        now = self.wall_clock()
        self.bus.publish(self.keys.robot(self.robot, "clock"), ClockEcho(self.robot, probe.seq, probe.sent_ns, now))

    def on_serial(self, direction: str, data: bytes) -> None:
        """The driver's tap: raw serial traffic goes to the log (called from inside driver calls, under the lock)."""
        self._outbox.append(
            (self.keys.robot(self.robot, "serial"), SerialTraffic(self.robot, self.clock(), direction, data.hex()))
        )

    def on_scenario_digest(self, received: ScenarioDigest) -> None:
        """The coordinator's scenario digest (published or answered): a match confirms, a mismatch is final."""
        verdict = self.digest.offer(received)
        if verdict is DigestState.CONFIRMED:
            with self._locked():
                self._token_due = True
                self._event(
                    "scenario",
                    f"scenario {self.digest.scenario_name!r} ({self.digest.digest[:SHORT]}) matches the"
                    f" {received.source}'s: schedules accepted",
                )
                if self.state is BaseState.STARTING:
                    self._set_state(BaseState.IDLE, "")
        elif verdict is DigestState.MISMATCH:
            reason = self.digest.mismatch
            _log.error("%s", reason)
            with self._locked():
                self.controller.latch_stop(reason)
                self._send(0.0, 0.0)
                self._event("scenario_mismatch", reason)
                self._set_state(BaseState.STOPPED, reason)
            if self.on_fatal is not None:
                self.on_fatal(reason)

    def on_schedule(self, schedule: Schedule) -> None:
        """A new schedule for this robot (refused until the scenario digest matched)."""
        with self._locked():
            if schedule.robot != self.robot:
                self._event("schedule_rejected", f"schedule for {schedule.robot!r} on {self.robot!r}'s key")
                return
            if not self.schedule_freshness.accept(schedule.session, schedule.seq):
                # No "schedule_rejected" event: the coordinator counts those as answers to what it sent now.
                self._refused_replay("schedule", schedule.session, schedule.seq)
                return
            verdict = self.digest.state
            if verdict is not DigestState.CONFIRMED:
                why = self.digest.mismatch if verdict is DigestState.MISMATCH else self.waiting_reason
                self._event("schedule_rejected", f"{schedule.primitive} at t0={schedule.t0_ns} ignored: {why}")
                return
            problems = schedule_problems(schedule, self.scenario.base.wheel_speed_max_m_s)
            if problems:
                # Refused on arrival, whole: the current schedule (or rest) goes on; a bad one never reaches a tick.
                more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
                self._event("schedule_rejected", f"{schedule.primitive} at t0={schedule.t0_ns}: {problems[0]}{more}")
                return
            self.controller.set_schedule(schedule)
            self._event("schedule", f"{schedule.primitive} d={schedule.distance_m:.3f} m at t0={schedule.t0_ns}")

    @property
    def replays(self) -> int:
        """Tracker frames and schedules refused as already had."""
        return self.frame_freshness.total_refused() + self.schedule_freshness.total_refused()

    def _refused_replay(self, what: str, session: int, seq: int) -> None:
        # Loud once, then quiet: a replaying source must not flood the log (the count is in every status).
        level = logging.WARNING if self.replays == 1 else logging.DEBUG
        _log.log(
            level,
            "%s: %s %d of session %d refused: already had (a replay or a duplicate)",
            self.robot,
            what,
            seq,
            session,
        )

    def on_estop(self, estop: EStop, identity: str) -> None:
        """Emergency stop from `identity` (the key it came on, not the payload's claim): zero speed now, latched."""
        with self._locked():
            self.controller.latch_stop(estop_reason(identity, estop.reason))
            self._send(0.0, 0.0)
            self._set_state(BaseState.STOPPED, self.controller.latched_reason)

    def on_coordinator(self, alive: bool) -> None:
        """The coordinator's liveliness token appeared or vanished."""
        with self._locked():
            if alive:
                self._coordinator_seen = True
                return
            if self._coordinator_seen:
                self.controller.latch_stop(StopReason.COORDINATOR_LOST)
                self._send(0.0, 0.0)
                self._set_state(BaseState.STOPPED, StopReason.COORDINATOR_LOST)

    def on_partner(self, alive: bool) -> None:
        """The partner robot's liveliness token appeared or vanished."""
        with self._locked():
            self.controller.partner(alive, self._cell_t_ns)
            if not alive:
                self._event("partner", f"{self.partner} lost")
                # Act now rather than at the next frame: the team stop must not wait for the tracker.
                self._tick(self._cell_t_ns)

    # -- the loop ----------------------------------------------------------------------------------------

    def _tick(self, t_ns: int, frame_seq: int = -1) -> None:
        est = self.estimator.estimate(self.robot, t_ns)
        out = self.controller.tick(est, t_ns)
        self.ticks += 1
        self._events(list(out.events))
        sched = self.controller.schedule
        self._send(
            out.command.left_m_s,
            out.command.right_m_s,
            t_ns,
            tick=frame_seq >= 0,
            frame_seq=frame_seq,
            schedule_t0_ns=sched.t0_ns if sched is not None else -1,
            reason=out.reason,
        )
        if out.state is BaseState.IDLE and self.digest.state is DigestState.PENDING:
            self._set_state(BaseState.STARTING, self.waiting_reason)
        else:
            self._set_state(out.state, out.reason)

    def _tick_fault(self, err: Exception) -> None:
        """Stop the base, drop the schedule and report the fault (loudly once, then counted)."""
        self.tick_faults += 1
        self.controller.set_schedule(None)
        with contextlib.suppress(ConnectionError):  # a lost port stops the base by its own dead-man timer
            self.driver.drive(0.0, 0.0)
        detail = f"control tick failed ({type(err).__name__}: {err}); base stopped, schedule dropped"
        if self.tick_faults == 1:
            _log.exception("%s: %s", self.robot, detail)
        self._event("fault", detail if self.tick_faults == 1 else f"{detail} (fault {self.tick_faults})")
        self._set_state(BaseState.STOPPED, "control tick failed")

    def _send(
        self,
        left: float,
        right: float,
        t_ns: int | None = None,
        *,
        tick: bool = False,
        frame_seq: int = -1,
        schedule_t0_ns: int = -1,
        reason: str = "",
    ) -> None:
        t = self._cell_t_ns if t_ns is None else t_ns
        try:
            sent_left, sent_right = self.driver.drive(left, right)
        except ConnectionError as err:
            self._set_state(BaseState.DISCONNECTED, str(err))
            return
        self._sent_wall, self._sent_cell_ns = self.clock(), t
        cmd = WheelCommand(self.robot, t, sent_left, sent_right, tick, frame_seq, schedule_t0_ns, reason)
        # Only the last one is kept: a list of every command grew without bound over a run, and the garbage
        # collector's passes over it showed as tens of milliseconds of latency.
        self.last_command = cmd
        self._outbox.append((self.keys.robot(self.robot, "cmd"), cmd))

    def _watch(self) -> None:
        period = self.settings.watchdog_period_s
        while not self._stop.wait(period):
            try:
                self._declare_token()
                self._watch_once()
            except Exception:  # the watchdog must outlive any single failure
                _log.exception("watchdog of %s failed", self.robot)

    def _declare_token(self) -> None:
        # Here, not in the digest's callback: a declaration from inside a Zenoh callback risks its runtime's locks.
        if self._token_due and not self._token_declared and self.digest.state is DigestState.CONFIRMED:
            self._token_declared = True
            self.bus.declare_token(self.keys.robot(self.robot, "alive"))

    def _watch_once(self) -> None:
        now = self.clock()
        with self._locked():
            last = self._last_frame_wall
            timeout = round(self.settings.tracking_timeout_s * NS)
            # A held cell that used its granted time sends no frames until the coordinator grants more.
            held = self._held_clock and self._cell_t_ns >= self._granted_ns
            if last is not None and held:
                self._last_frame_wall = last = now
            if last is not None and now - last > timeout and not self._tracking_lost:
                self._tracking_lost = True
                self._send(0.0, 0.0)
                self._event("stale", f"no tracker frame for {(now - last) / NS:.2f} s: base stopped")
                self._set_state(BaseState.STOPPED, StopReason.STALE_TRACKING)
            # The dead-man on a held (simulated) clock: the cell time since the last command, on the driver's clock.
            self.driver.service(self._sent_wall + (self._cell_t_ns - self._sent_cell_ns) if self._held_clock else now)
            for sample in self.driver.poll():
                self.odometry_mm = (sample.left_mm, sample.right_mm)
            self._watch_sensors(now)
            if self.driver.state is LinkState.DISCONNECTED:
                self._set_state(BaseState.DISCONNECTED, StopReason.SERIAL_PORT_LOST)
                if self.driver.reconnect(now):
                    self._event("reconnected", "serial port reopened; base stays stopped until the next schedule")
                    self.controller.set_schedule(None)
                    if self.digest.state is DigestState.PENDING:
                        self._set_state(BaseState.STARTING, self.waiting_reason)
                    else:
                        self._set_state(BaseState.IDLE, "")
            if now - self._last_status_wall > round(self.settings.status_period_s * NS):
                self._publish_status()

    def _watch_sensors(self, now: int) -> None:
        """A base that stops streaming with its port open (switched off, dropped to Passive) is a fault."""
        frames = self.driver.frames
        if frames != self._sensor_frames:
            self._sensor_frames = frames
            self._last_sensor_wall = now
            if self._base_silent:
                self._base_silent = False
                self._event("base", "sensor frames resumed; the base stays stopped until the task restarts")
            return
        last = self._last_sensor_wall
        if last is None or self._base_silent or self.driver.state is not LinkState.CONNECTED:
            return
        silent_s = (now - last) / NS
        if silent_s > self.settings.sensor_timeout_s:
            self._base_silent = True
            self.controller.latch_stop(StopReason.BASE_SILENT)
            self._send(0.0, 0.0)
            self._event("fault", f"no sensor frame from the base for {silent_s:.2f} s (powered off or in Passive)")
            self._set_state(BaseState.STOPPED, StopReason.BASE_SILENT)

    # -- outputs -----------------------------------------------------------------------------------------

    def _set_state(self, state: BaseState, reason: str) -> None:
        if (state, reason) != (self.state, self.reason):
            why = f": {reason}" if reason else ""
            self._event("state", f"{self.state.value} -> {state.value}{why}")
            self.state, self.reason = state, reason
            self._publish_status()

    def _publish_status(self) -> None:
        self._last_status_wall = self.clock()
        sched = self.controller.schedule
        counters = self.driver.counters
        left_mm, right_mm = self.odometry_mm
        battery = self.driver.battery
        self._outbox.append(
            (
                self.keys.robot(self.robot, "status"),
                BaseStatus(
                    robot=self.robot,
                    t_ns=self._cell_t_ns,
                    state=self.state,
                    reason=self.reason,
                    primitive=sched.primitive if sched is not None else "",
                    left_mm=left_mm,
                    right_mm=right_mm,
                    frames=counters.frames,
                    checksum_errors=counters.checksum_errors,
                    deadman_stops=counters.deadman_stops,
                    reconnects=counters.reconnects,
                    loop_ticks=self.loop.ticks,
                    loop_p50_ms=self.loop.percentile_ms(50.0),
                    loop_p99_ms=self.loop.percentile_ms(99.0),
                    loop_max_ms=self.loop.max_ns / 1e6,
                    loop_late=self.loop.late,
                    protocol=self.driver.PROTOCOL,
                    rejected=self.rejected(),
                    battery=-1.0 if battery is None or not battery.fraction >= 0.0 else battery.fraction,
                    charging="" if battery is None else battery.charging,
                    replays=self.replays,
                ),
            )
        )

    def rejected(self) -> int:
        """Everything refused so far: undecodable bus messages and refused schedules."""
        return self.schedules_rejected + sum(sum(d.rejected.values()) for d in self.bus.decoders)

    def _event(self, kind: str, detail: str) -> None:
        if kind == "schedule_rejected":
            self.schedules_rejected += 1
        self._events([Event(self._cell_t_ns, f"daemon.{self.robot}", kind, detail)])

    def _events(self, events: list[Event]) -> None:
        for e in events:
            _log.info("%s %s: %s", e.source, e.kind, e.detail)
            self._outbox.append((self.keys.events_from(self.robot), e))


class _Locked:
    """`with daemon._locked():` as a plain object (the generator context manager it replaces cost ~4 µs a frame).

    Re-entrant (the daemon's RLock); the outermost exit takes the outbox and publishes it after releasing the lock:
    publishing from under it could deadlock with Zenoh's own threads.
    """

    __slots__ = ("_d",)

    def __init__(self, daemon: RobotDaemon) -> None:
        self._d = daemon

    def __enter__(self) -> None:
        d = self._d
        d._lock.acquire()
        d._depth += 1

    def __exit__(self, *exc: object) -> None:
        d = self._d
        d._depth -= 1
        if d._depth:
            d._lock.release()
            return
        out, d._outbox = d._outbox, []
        d._lock.release()
        if out:
            d._flush_outbox(out)
