"""One robot's controller: its schedule, its follower and every reason to stop its base.

The same object runs in the lockstep simulation and in the on-robot daemon, so what is tested in simulation is
what drives the hardware. It is pure: inputs are the robot's pose estimate, the schedule, the time (cell clock)
and the safety inputs (e-stop, coordinator and partner liveliness); the output is a wheel command and events.

Stops, and how they end:
- no schedule, or the last one ended (the final point is held for `hold_after_end_s`, as in lockstep): idle;
- stale or missing tracking of this robot: zero speed until a fresh pose comes;
- e-stop, loss of the coordinator: latched; only `reset()` (a new task) clears it;
- loss of the partner robot while a primitive is under way (team stop): latched for this schedule; a new
  schedule clears it.
Every reason is a `messages.stop_reason.StopReason` (its text on the wire, e-stops with their detail).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from estimator.body_filter import BodyEstimate
from executor.follower import FollowerGains, follow_values
from executor.limits import push_speed_cap
from executor.trajectory import reference_values
from geometry.units import NS
from messages.control import Event, Schedule, WheelCommand
from messages.runtime import BaseState
from messages.scenario import Scenario
from messages.stop_reason import StopReason


def follower_gains(scenario: Scenario, robot: str | None = None) -> FollowerGains:
    """The follower's gains and limits from the scenario, with `robot`'s calibration (`[calibration.<robot>]`)."""
    ctl = scenario.control
    cal = scenario.calibration_of(robot) if robot is not None else None
    return FollowerGains(
        gain_per_s=ctl.gain_per_s,
        offset_m=ctl.offset_m,
        wheel_base_m=scenario.base.wheel_base_m if cal is None or cal.wheel_base_m is None else cal.wheel_base_m,
        wheel_speed_max_m_s=scenario.base.wheel_speed_max_m_s,
        push_speed_max_m_s=push_speed_cap(scenario),
        left_scale=1.0 if cal is None else cal.left_scale,
        right_scale=1.0 if cal is None else cal.right_scale,
        latency_s=0.0 if cal is None else cal.latency_s,
    )


@dataclass(frozen=True)
class ControlOutput:
    """One tick's result.

    Attributes:
        command: wheel speeds to send.
        state: following, idle or stopped.
        reason: why stopped (a `StopReason`, with its detail for an e-stop; "" otherwise).
        events: what changed this tick.
    """

    command: WheelCommand
    state: BaseState
    reason: str
    events: tuple[Event, ...]


class RobotController:
    """Schedule following with the safety stops of one robot."""

    def __init__(self, robot: str, gains: FollowerGains, hold_after_end_s: float = 0.3) -> None:
        """A controller for `robot`; after a schedule ends it holds the final point for `hold_after_end_s`."""
        self.robot = robot
        self.hold_after_end_ns = round(hold_after_end_s * NS)
        self.gains = gains
        self.source = f"executor.{robot}"
        self.schedule: Schedule | None = None
        self._latched = ""
        self._team_stop: StopReason = StopReason.NONE
        self._partner_alive = True
        self._limited = False
        self._saturated = False
        self._stale = False
        self._last_reason = ""
        # End time of the schedule it was computed for (a schedule is immutable; compared by identity).
        self._end_of: Schedule | None = None
        self._end_ns = 0
        # The last command's unicycle speed and spin, to predict the pose over a calibrated latency.
        self._last_v = 0.0
        self._last_om = 0.0

    def set_schedule(self, schedule: Schedule | None) -> None:
        """Follow `schedule` from now on (None: hold still). A new schedule clears a team stop."""
        self.schedule = schedule
        self._team_stop = StopReason.NONE

    def latch_stop(self, reason: str) -> None:
        """Stop until `reset()` (e-stop, lost coordinator, scenario mismatch); the first reason is kept.

        Args:
            reason: a latched `StopReason`, or the text of one with its detail (`estop_reason(...)`).
        """
        if not self._latched:
            self._latched = reason

    @property
    def latched_reason(self) -> str:
        """Why a latched stop holds ("" when none)."""
        return self._latched

    def reset(self) -> None:
        """Clear latched stops (a new task)."""
        self._latched = ""
        self._team_stop = StopReason.NONE

    def partner(self, alive: bool, t_ns: int) -> None:
        """The partner robot's liveliness; losing it during a primitive is a team stop."""
        self._partner_alive = alive
        if not alive and self.active(t_ns):
            self._team_stop = StopReason.PARTNER_LOST

    def impose_team_stop(self, stopped: bool) -> None:
        """Set the team stop as a recorded tick had it (replay: the partner's liveliness is an input there).

        Args:
            stopped: the recorded tick was stopped for the partner's loss.
        """
        self._team_stop = StopReason.PARTNER_LOST if stopped else StopReason.NONE

    def active(self, t_ns: int) -> bool:
        """A schedule is under way at `t_ns` (started and not finished)."""
        s = self.schedule
        if s is None:
            return False
        return s.t0_ns <= t_ns <= s.t0_ns + round(s.duration_s * NS)

    def tick(self, estimate: BodyEstimate | None, t_ns: int) -> ControlOutput:
        """The wheel command at `t_ns` from this robot's pose estimate."""
        pose = None if estimate is None else (estimate.x_m, estimate.y_m, estimate.theta_rad, estimate.stale)
        left, right, state, stop, events = self.tick_pose(pose, t_ns)
        return ControlOutput(WheelCommand(self.robot, t_ns, left, right), state, stop, events)

    def tick_pose(
        self, pose: tuple[float, float, float, bool] | None, t_ns: int
    ) -> tuple[float, float, BaseState, str, tuple[Event, ...]]:
        """`tick` on the estimate's (x, y, θ, stale), returning (left, right, state, reason, events).

        The lockstep's path: the same controller without the message objects (`tick` wraps this one).
        """
        events: list[Event] = []
        if not self._partner_alive and self.active(t_ns) and not self._team_stop:
            self._team_stop = StopReason.PARTNER_LOST
        stop: str = self._latched or self._team_stop
        state = BaseState.STOPPED
        if not stop:
            stop, state, left, right = self._follow(pose, t_ns, events)
        else:
            left = right = 0.0
        if state is not BaseState.FOLLOWING:
            self._last_v = self._last_om = 0.0
        if stop and stop != self._last_reason:
            events.append(Event(t_ns, self.source, "stop", stop))
        if not stop and self._last_reason:
            events.append(Event(t_ns, self.source, "resume", f"cleared: {self._last_reason}"))
        self._last_reason = stop
        return left, right, state, stop, tuple(events)

    def _follow(
        self, pose: tuple[float, float, float, bool] | None, t_ns: int, events: list[Event]
    ) -> tuple[str, BaseState, float, float]:
        sched = self.schedule
        if sched is None:
            return StopReason.NONE, BaseState.IDLE, 0.0, 0.0
        if sched is not self._end_of:
            self._end_of, self._end_ns = sched, sched.t0_ns + round(sched.duration_s * NS)
        if t_ns > self._end_ns + self.hold_after_end_ns:
            # Past its end a schedule is stale: the base rests (as lockstep does while the part is sensed).
            return StopReason.NONE, BaseState.IDLE, 0.0, 0.0
        if pose is None or pose[3]:
            if not self._stale:
                events.append(Event(t_ns, self.source, "stale", "no fresh pose: base stopped"))
            self._stale = True
            return StopReason.STALE_TRACKING, BaseState.STOPPED, 0.0, 0.0
        self._stale = False
        g = self.gains
        x, y, psi = pose[0], pose[1], pose[2]
        t_ref = t_ns
        if g.latency_s > 0.0:
            # The pose is the tracker's of `latency` ago and the command acts now: follow the reference of now,
            # from the pose the last command has moved the base to since.
            tau = g.latency_s
            v, om = self._last_v, self._last_om
            mid = psi + 0.5 * om * tau
            x, y, psi = x + v * tau * math.cos(mid), y + v * tau * math.sin(mid), psi + om * tau
            t_ref = t_ns + round(tau * NS)
        rx, ry, rvx, rvy, facing, rate, reverse, _, push, _ = reference_values(sched, t_ref)
        left, right, v_cmd, om_cmd, _, limited, saturated = follow_values(
            x, y, psi, rx, ry, rvx, rvy, facing, rate, reverse, push, g
        )
        self._last_v, self._last_om = v_cmd, om_cmd
        if g.left_scale != 1.0 or g.right_scale != 1.0:
            # What the wheels should do, sent as what they must be told (a wheel at 1.02 is told 2 % less).
            left, right = left / g.left_scale, right / g.right_scale
        # Rising edges only: a limit that bites is reported once per episode, not once per tick.
        if limited and not self._limited:
            events.append(Event(t_ns, self.source, "speed_limit", "push speed capped by Eq. 8"))
        if saturated and not self._saturated:
            events.append(Event(t_ns, self.source, "wheel_saturation", "wheel limit"))
        self._limited, self._saturated = limited, saturated
        if not (math.isfinite(left) and math.isfinite(right)):
            return StopReason.NON_FINITE_COMMAND, BaseState.STOPPED, 0.0, 0.0
        return StopReason.NONE, BaseState.FOLLOWING, left, right
