"""The coordinator: the bus as a `Cell` of the task loop, what `tandem run` runs (sim backend or hardware).

It senses through the tracker frames on the bus (time is the cell clock they carry), hands each robot daemon
its schedule, and waits on the cell clock. Every decision is the `TaskLoop`'s (`tandem.task.loop`), the same
loop `tandem trials` runs in the lockstep world. What only the bus adds is the faults: a robot's liveliness
token gone, the tracker silent, an e-stop, a robot reporting a stop during a primitive. Any of them sends an
e-stop at once, so both robots stop, and ends the task `aborted: …`.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

from estimator.cell_estimator import CellEstimator, filter_limits, marker_offsets
from geometry.se2 import Pose
from geometry.units import NS
from messages.control import Event, Schedule
from messages.freshness import Freshness, new_session
from messages.keys import COORDINATOR, TRACKER, CellKeys, partner_of
from messages.runtime import BaseState, BaseStatus, BodyState, Estimate, EStop, Plan, PlannedPush
from messages.scenario import Scenario
from messages.stop_reason import StopReason, estop_reason
from messages.tracker import TrackerFrame
from tandem.bus.config_digest import DigestServer, serve_scenario_digest
from tandem.bus.session import Bus
from tandem.cell.sim_clock import clock_grant, clock_key, period_end, period_ns
from tandem.task.loop import SENSE_MARGIN_S, LoopResult, Progress, TaskAbortedError, TaskLoop
from tandem.task.model import TaskModel

_log = logging.getLogger(__name__)


ESTOP_GRACE_S = 0.3
"""How long an e-stop a robot reports obeying may take to reach the coordinator itself [s of wall]."""


@dataclass(frozen=True)
class CoordinatorSettings:
    """Fault limits.

    Attributes:
        tracker_timeout_s: no tracker frame for this long (wall clock) aborts [s].
        start_timeout_s: waiting this long for robots and tracker at the start aborts [s].
        start_delay_s: schedules start this long after they are sent (cell clock) [s].
        frame_jump_s: a tracker frame may be stamped at most this far ahead of the cell clock, plus what the wall
            clock allows since the last frame, in cell time [s].
        max_clock_rate: the fastest the cell clock runs against the wall clock (a sim cell's `--speed`; 1 on
            hardware): with `frame_jump_s`, what a frame's stamp may be ahead of the last one.
        holds_clock: the cell's clock is held by this coordinator (a simulated cell, `tandem.cell.sim_clock`): it
            grants the cell time to the end of each wait, on a period boundary, and before a primitive's time
            runs it waits until each daemon has taken its schedule. The tracker timeout counts from the grant.
        ack_timeout_s: with `holds_clock`, the longest wait for a daemon to take its schedule (wall clock) [s].
        initial_s: with `holds_clock`, the cell time granted before the task, for every body to be seen [s].
    """

    tracker_timeout_s: float = 1.0
    start_timeout_s: float = 30.0
    start_delay_s: float = 0.3
    frame_jump_s: float = 1.0
    max_clock_rate: float = 100.0
    holds_clock: bool = False
    ack_timeout_s: float = 2.0
    initial_s: float = 0.2


class Coordinator:
    """Runs one task over the bus."""

    def __init__(
        self,
        scenario: Scenario,
        model: TaskModel,
        bus: Bus,
        keys: CellKeys,
        settings: CoordinatorSettings | None = None,
        wall: Callable[[], float] = time.monotonic,
        pushes: tuple[PlannedPush, ...] = (),
        progress: Callable[[Progress], None] | None = None,
    ) -> None:
        """A coordinator for `scenario` along `model`'s path.

        Args:
            scenario: the resolved scenario.
            model: the planned path and rotation envelopes.
            bus: this process's session.
            keys: the cell's keys.
            settings: fault limits.
            wall: the wall clock, for the tracker timeout [s].
            pushes: the nominal plan it publishes.
            progress: the task loop's progress reports (for a status line).
        """
        self.pushes = pushes
        self.scenario = scenario
        self.model = model
        self.bus = bus
        self.keys = keys
        self.settings = settings or CoordinatorSettings()
        self.wall = wall
        self.estimator = CellEstimator(scenario.bodies, filter_limits(scenario), marker_offsets(scenario))
        self._cond = threading.Condition()
        self._t_ns = -1
        # A frame wakes the waiting task loop only once the cell clock reaches what it waits for: a wake-up per
        # frame (100 a sim second) cost the coordinator's process most of a core at high --speed. The waits time
        # out every 50 ms regardless, so the tracker timeout is checked as before; faults notify at once.
        self._wake_ns = 0
        self._last_frame_wall = wall()
        self.rejected_frames = 0  # tracker frames stamped implausibly far ahead (see CoordinatorSettings)
        self._alive: dict[str, bool] = dict.fromkeys(scenario.robot_ids, False)
        self._fault = ""
        self.last_status: dict[str, BaseStatus] = {}  # each robot's newest, for the run's summary
        self._active = False
        self._stopped_for = ""
        self._digest: DigestServer | None = None
        self.events: list[Event] = []
        self.progress = progress
        self.period_ns = period_ns(scenario)
        self._granted_ns = 0  # cell time granted to a held clock
        self._sent: dict[str, int] = dict.fromkeys(scenario.robot_ids, 0)  # schedules sent to each robot
        self._taken: dict[str, int] = dict.fromkeys(scenario.robot_ids, 0)  # ... and taken (or refused) by it
        self.late_acks = 0  # primitives whose schedules a daemon had not taken after `ack_timeout_s`
        # Statuses refused because they spoke for another robot than the key's, by the key's robot.
        self.claims_refused: dict[str, int] = dict.fromkeys(scenario.robot_ids, 0)
        self._estops: dict[str, str] = {}  # the reason of each e-stop received, by its sender (the key's identity)
        self.session = new_session()  # of the schedules it sends (`messages.freshness`)
        self._schedule_seq = 0
        self.frames = Freshness()  # the tracker frames taken: replayed and duplicated ones are refused

    def start(self) -> None:
        """Subscribe, declare the coordinator's liveliness token and serve the scenario digest."""
        k = self.keys
        self.bus.subscribe(k.tracker_frame, TrackerFrame, lambda _k, f: self._on_frame(f))
        self.bus.subscribe(k.estop, EStop, lambda key, e: self._on_estop(CellKeys.estop_identity(key), e))
        for rid in self.scenario.robot_ids:
            self.bus.watch_liveliness(k.robot(rid, "alive"), functools.partial(self._on_alive_key, rid))
            self.bus.subscribe(k.robot(rid, "status"), BaseStatus, functools.partial(self._on_status_key, rid))
            if self.settings.holds_clock:
                self.bus.subscribe(k.events_from(rid), Event, functools.partial(self._on_robot_event, rid))
        self.bus.declare_token(k.coordinator_alive)
        # Daemons and the sim cell move only once their own resolved scenario matches this one.
        self._digest = serve_scenario_digest(self.bus, k, self.scenario)

    def stop(self) -> None:
        """Stop serving the scenario digest (closing the bus does too)."""
        if self._digest is not None:
            self._digest.stop()

    # -- inputs ------------------------------------------------------------------------------------------

    def _on_frame(self, frame: TrackerFrame) -> None:
        with self._cond:
            if not self.frames.accept(frame.session, frame.seq):
                if self.frames.total_refused() == 1:
                    _log.warning(
                        "tracker frame %d of session %d refused: already had (a replay)", frame.seq, frame.session
                    )
                return
            if self._t_ns >= 0:
                # The cell clock only moves forward: one frame stamped far ahead would leave every later one
                # "older" and freeze the task. A stamp further ahead than the wall clock allows is refused.
                elapsed = max(0.0, self.wall() - self._last_frame_wall)
                allowed = self.settings.frame_jump_s + elapsed * self.settings.max_clock_rate
                if frame.t_ns > self._t_ns + round(allowed * NS):
                    self.rejected_frames += 1
                    level = logging.WARNING if self.rejected_frames == 1 else logging.DEBUG
                    ahead = (frame.t_ns - self._t_ns) / NS
                    _log.log(
                        level, "tracker frame %d refused: stamped %.3f s ahead of the cell clock", frame.seq, ahead
                    )
                    return
            self.estimator.update(frame)
            self._t_ns = max(self._t_ns, frame.t_ns)
            self._last_frame_wall = self.wall()
            if self._t_ns >= self._wake_ns:
                self._cond.notify_all()

    def _on_estop(self, identity: str, estop: EStop) -> None:
        # The key names the sender (the router admits only that identity there); the payload's `source` is a
        # claim nobody checks, so it is not what the stop records.
        with self._cond:
            self._estops.setdefault(identity, estop.reason)
        if identity != COORDINATOR:
            self._set_fault(estop_reason(identity, estop.reason))

    def _on_alive_key(self, robot: str, _key: str, alive: bool) -> None:
        self._on_alive(robot, alive)

    def _on_alive(self, robot: str, alive: bool) -> None:
        with self._cond:
            was = self._alive[robot]
            self._alive[robot] = alive
            self._cond.notify_all()
        if was and not alive:
            self._set_fault(f"robot {robot} lost")

    def _on_robot_event(self, robot: str, _key: str, event: Event) -> None:
        # A daemon reports every schedule it is sent, once: taken ("schedule") or refused ("schedule_rejected").
        if event.kind in ("schedule", "schedule_rejected"):
            with self._cond:
                self._taken[robot] += 1
                self._cond.notify_all()

    def dropped(self) -> dict[str, dict[str, int]]:
        """Messages dropped for what they did, by reason and by the identity that sent them (none: empty)."""
        with self._cond:
            claims = {rid: n for rid, n in self.claims_refused.items() if n}
            replays = self.frames.total_refused()
        out: dict[str, dict[str, int]] = {}
        if claims:
            out["speaks_for_other"] = claims
        if replays:
            out["replayed"] = {TRACKER: replays}
        # Every subscription of this process's session over its rate limit, by the identity of the key.
        limited: dict[str, int] = {}
        for gate in self.bus.gates:
            for key, n in list(gate.limited.items()):
                who = self.keys.writer_of(key)
                limited[who] = limited.get(who, 0) + n
        if limited:
            out["rate"] = dict(sorted(limited.items()))
        return out

    def rejected(self) -> int:
        """What this process refused: tracker frames stamped implausibly and undecodable bus messages."""
        return self.rejected_frames + sum(sum(d.rejected.values()) for d in self.bus.decoders)

    def _on_status_key(self, robot: str, _key: str, status: BaseStatus) -> None:
        # The key names the robot (only its daemon may publish there); a status naming another robot is a daemon
        # speaking for its partner: refused, counted, and never filed under the robot it names.
        if status.robot != robot:
            with self._cond:
                self.claims_refused[robot] += 1
                first = self.claims_refused[robot] == 1
            if first:
                _log.warning("status on %s's key names robot %r: refused (counted in the summary)", robot, status.robot)
            return
        self._on_status(status)

    def _on_status(self, status: BaseStatus) -> None:
        self.last_status[status.robot] = status
        if status.state in (BaseState.STOPPED, BaseState.DISCONNECTED) and self._active:
            if StopReason.of(status.reason) is StopReason.ESTOP:
                self._on_estop_claim(status.robot, status.reason)
            elif StopReason.of(status.reason) is StopReason.PARTNER_LOST:
                # The robot stopped because its partner's liveliness token went: the partner's loss is the cause,
                # whether its token or this status reaches us first.
                partner = partner_of(self.scenario.robot_ids, status.robot)
                self._set_fault(f"robot {partner} lost")
            else:
                self._set_fault(f"robot {status.robot} stopped: {status.reason}")

    def _on_estop_claim(self, robot: str, reason: str) -> None:
        """`robot` says it stopped for an e-stop: the cause is that e-stop as its sender's key gave it, if it came.

        Its own message may reach this process after the status (its callback runs on another thread), so an
        e-stop not seen yet gets `ESTOP_GRACE_S`; one that never comes is no one's e-stop, and the cause is the robot
        that stopped, quoting what it said.
        """
        claimed = reason.removeprefix(f"{StopReason.ESTOP.value} from ").split(":", 1)[0]

        def decide(final: bool) -> bool:
            with self._cond:
                sent = self._estops.get(claimed)
            if sent is not None:
                self._set_fault(estop_reason(claimed, sent))
            elif final:
                self._set_fault(f"robot {robot} stopped for an e-stop that never reached the coordinator ({reason})")
            return sent is not None

        if decide(final=False):
            return
        timer = threading.Timer(ESTOP_GRACE_S, decide, kwargs={"final": True})
        timer.daemon = True
        timer.start()

    def _set_fault(self, reason: str) -> None:
        with self._cond:
            if not self._fault:
                self._fault = reason
            self._cond.notify_all()

    # -- waiting -----------------------------------------------------------------------------------------

    def _grant(self, t_ns: int) -> None:
        """Grant a held clock cell time up to `t_ns` (again: a grant lost on the way costs one retry); caller holds
        `_cond`."""
        if not self.settings.holds_clock:
            return
        if t_ns > self._granted_ns:
            self._granted_ns = t_ns
            # The cell was held while this coordinator decided: its silence counts from now.
            self._last_frame_wall = self.wall()
        self.bus.publish(clock_key(self.keys), clock_grant(self._granted_ns))

    def _check(self) -> None:
        silent = self.wall() - self._last_frame_wall
        if not self._fault and silent > self.settings.tracker_timeout_s:
            self._fault = f"no tracker frame for {silent:.1f} s"
        if self._fault:
            self._stop_robots(self._fault)
            raise TaskAbortedError(self._fault)

    def _stop_robots(self, reason: str) -> None:
        """E-stop both robots, once per fault, before anything else happens."""
        if self._stopped_for != reason:
            self._stopped_for = reason
            self.bus.publish(self.keys.estop_from(COORDINATOR), EStop(max(self._t_ns, 0), COORDINATOR, reason))

    def wait_for_cell(self) -> None:
        """Wait until both robots are alive and every body has been seen.

        A held clock runs only once both robots are alive (so both daemons see every frame), to `initial_s`, then
        a period at a time until every body has been seen.
        """
        deadline = self.wall() + self.settings.start_timeout_s
        held = self.settings.holds_clock
        with self._cond:
            while True:
                if self._fault:
                    self._stop_robots(self._fault)
                    raise TaskAbortedError(self._fault)
                alive = all(self._alive.values())
                initial = period_end(round(self.settings.initial_s * NS), self.period_ns) if held else 0
                ready = alive and self._t_ns >= max(initial, self._granted_ns)
                if ready and all(self.estimator.estimate(b, self._t_ns) is not None for b in self.scenario.bodies):
                    return
                if held and alive:
                    # To `initial_s`, then a period more while a body is still unseen (the frames decide, not the wall).
                    caught_up = self._granted_ns >= initial and self._t_ns >= self._granted_ns
                    self._grant(self._granted_ns + self.period_ns if caught_up else max(initial, self._granted_ns))
                if self.wall() > deadline:
                    missing = [r for r, a in self._alive.items() if not a]
                    msg = f"cell not ready after {self.settings.start_timeout_s:g} s (robots missing: {missing})"
                    self._stop_robots(msg)
                    raise TaskAbortedError(msg)
                self._cond.wait(0.05)

    def wait_until(self, t_ns: int) -> int:
        """Block until the cell clock reaches `t_ns`; returns the cell time then.

        A held clock is granted the first period boundary at or after `t_ns`, where it stops: the wait ends there.
        """
        if self.settings.holds_clock:
            t_ns = period_end(t_ns, self.period_ns)
        with self._cond:
            self._wake_ns = t_ns
            try:
                while self._t_ns < t_ns:
                    self._grant(t_ns)
                    self._check()
                    self._cond.wait(0.05)
            finally:
                self._wake_ns = 0  # wait_for_cell, and any other waiter, hears every frame again
            self._check()
            return self._t_ns

    def now(self) -> int:
        """Cell time of the newest frame [ns]."""
        with self._cond:
            return self._t_ns

    # -- the Cell of the task loop ------------------------------------------------------------------------

    @property
    def start_delay_ns(self) -> int:
        """Schedules start this long after they are sent, so both daemons have them [ns]."""
        return round(self.settings.start_delay_s * NS)

    def now_ns(self) -> int:
        """Cell time of the newest frame [ns]."""
        return max(self.now(), 0)

    def sense_part(self, window_s: float) -> Pose | None:
        """Wait the window (and a margin) of cell time, publish the estimate, return the part's averaged pose."""
        t = self.wait_until(self.now() + round((window_s + SENSE_MARGIN_S) * NS))
        with self._cond:
            est = self.estimator.sense("part", t, window_s)
            bodies = [(b, self.estimator.estimate(b, t)) for b in self.scenario.bodies]
        states = tuple(
            BodyState(name, e.x_m, e.y_m, e.theta_rad, e.vx_m_s, e.vy_m_s, e.omega_rad_s, e.age_s, e.stale)
            for name, e in bodies
            if e is not None
        )
        self.bus.publish(self.keys.estimate, Estimate(t, states))
        return None if est is None else (est.x_m, est.y_m, est.theta_rad)

    def robot_poses(self) -> tuple[Pose, Pose] | None:
        """The newest robot estimates."""
        t = self.now()
        with self._cond:
            ests = [self.estimator.estimate(r, t) for r in self.scenario.robot_ids]
        if ests[0] is None or ests[1] is None:
            return None
        return (ests[0].x_m, ests[0].y_m, ests[0].theta_rad), (ests[1].x_m, ests[1].y_m, ests[1].theta_rad)

    def execute(self, schedules: Sequence[Schedule], until_ns: int) -> None:
        """Publish each robot's schedule; wait for the cell clock, a robot's stop meanwhile is a fault."""
        self._active = True
        try:
            for sch in schedules:
                with self._cond:
                    self._sent[sch.robot] += 1
                    self._schedule_seq += 1
                    numbered = replace(sch, session=self.session, seq=self._schedule_seq)
                self.bus.publish(self.keys.robot(sch.robot, "schedule"), numbered)
            if self.settings.holds_clock:
                self._wait_for_schedules_taken()
            self.wait_until(until_ns)
        finally:
            self._active = False

    def _wait_for_schedules_taken(self) -> None:
        """Hold the clock until each daemon has taken (or refused) every schedule sent to it (at most
        `ack_timeout_s`): its first tick after the grant then follows it, however long the schedule took to come."""
        deadline = self.wall() + self.settings.ack_timeout_s
        with self._cond:
            while any(self._taken[r] < n for r, n in self._sent.items()):
                self._check()
                if self.wall() > deadline:
                    late = sorted(r for r, n in self._sent.items() if self._taken[r] < n)
                    self.late_acks += 1
                    _log.warning(
                        "%s had not taken its schedule after %.1f s: the cell clock runs on",
                        ", ".join(late),
                        self.settings.ack_timeout_s,
                    )
                    return
                self._cond.wait(0.01)

    def publish(self, kind: str, detail: str) -> None:
        """An event of the task, on the bus and in `events`."""
        self._event(kind, detail)

    # -- the task ----------------------------------------------------------------------------------------

    def publish_plan(self) -> None:
        """Publish the part's path and the nominal pushes."""
        path = self.model.path
        self.bus.publish(
            self.keys.plan,
            Plan(max(self.now(), 0), self.scenario.name, path.states, self.pushes, path.planning_time_s),
        )

    def run(self) -> LoopResult:
        """Wait for the cell, publish the plan, run the task loop; never raises for a fault (`aborted: …`)."""
        loop = TaskLoop(self.scenario, self.model, self, planned=len(self.pushes), progress=self.progress)
        try:
            self.wait_for_cell()
        except TaskAbortedError as err:
            self._event("abort", str(err))
            return LoopResult(outcome=f"aborted: {err}")
        self.publish_plan()
        return loop.run()

    def _event(self, kind: str, detail: str) -> None:
        e = Event(max(self.now(), 0), "coordinator", kind, detail)
        self.events.append(e)
        _log.info("coordinator %s: %s", kind, detail)
        self.bus.publish(self.keys.events_from(COORDINATOR), e)
