"""The lockstep simulated world as a `Cell` of the task loop: what `tandem trials` runs.

Time passes only when the loop waits (sensing, executing), one control period at a time, so deciding costs no
cell time and schedules start the moment they are made. Beside what the loop sees, the cell keeps the truth a
trial is judged by: the part's true pose at every tick and whether the part or a robot touched an obstacle.
"""

from __future__ import annotations

from collections.abc import Sequence

from geometry.part import PartGeometry
from geometry.se2 import Pose
from geometry.units import NS
from messages.control import Event, Schedule
from planner.workspace import ClearanceWatch, Footprint, WorkspaceChecker
from tandem.lockstep.simulation import Lockstep
from tandem.task.loop import SENSE_MARGIN_S


class LockstepCell:
    """A `Cell` over a `Lockstep` world, checking every tick against the workspace."""

    start_delay_ns = 0

    def __init__(self, loop: Lockstep, checker: WorkspaceChecker, part: PartGeometry) -> None:
        """Wrap `loop`; `checker` and `part` judge obstacle contact of the true bodies."""
        self.loop = loop
        self.world = loop.world
        self.checker = checker
        self._bare = Footprint(part.vertices, part.circumradius_m)
        self._radius = loop.scenario.robot.radius_m
        self._watch = ClearanceWatch(checker, self._bare, self._radius)
        self.trajectory: list[Pose] = []
        self.touched = False

    def _tick(self, schedules: Sequence[Schedule] | None) -> None:
        world = self.world
        self.loop.tick(schedules)
        self.trajectory.append(world.part_pose)
        if not self.touched:
            part_ok, robots_ok = self._watch.check(world.part_pose, [(rb.x_m, rb.y_m) for rb in world.robots])
            self.touched = not (part_ok and all(robots_ok))

    def now_ns(self) -> int:
        """The world's clock [ns]."""
        return self.world.t_ns

    def sense_part(self, window_s: float) -> Pose | None:
        """The robots rest for the window (and the margin); the part's window-averaged pose."""
        end = self.world.t_ns + round((window_s + SENSE_MARGIN_S) * NS)
        while self.world.t_ns < end:
            self._tick(None)
        est = self.loop.estimator.sense("part", self.world.t_ns, window_s)
        return None if est is None else (est.x_m, est.y_m, est.theta_rad)

    def robot_poses(self) -> tuple[Pose, Pose] | None:
        """The estimator's newest robot poses."""
        t = self.world.t_ns
        ests = [self.loop.estimator.estimate(rid, t) for rid in self.loop.scenario.robot_ids]
        if ests[0] is None or ests[1] is None:
            return None
        return (ests[0].x_m, ests[0].y_m, ests[0].theta_rad), (ests[1].x_m, ests[1].y_m, ests[1].theta_rad)

    def execute(self, schedules: Sequence[Schedule], until_ns: int) -> None:
        """Tick with the schedules until the world's clock reaches `until_ns`."""
        held = tuple(schedules)
        while self.world.t_ns < until_ns:
            self._tick(held)

    def publish(self, kind: str, detail: str) -> None:
        """Record the event with the control stack's (the run's events are counted by kind)."""
        self.loop.events.append(Event(self.world.t_ns, "coordinator", kind, detail))
