"""The whole assembly task in lockstep simulation: one `TaskLoop` in a `LockstepCell`, judged by the truth.

One run: the part starts at the task's start pose, the robots parked beside it; the path is the task model's
(planned once, shared by all runs); the task loop decides every primitive from the freshly sensed pose. Every
tick checks the true part and robot disks against the obstacles. A run succeeds when the loop reaches the goal,
the true final pose is within the goal tolerance and nothing touched an obstacle.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from executor.errors import PlanningError
from geometry.linalg import F64
from geometry.part import PartGeometry
from messages.scenario import Scenario
from planner.workspace import WorkspaceChecker
from sim_backend.cell import simulated_cell
from sim_backend.cell_errors import run_generators
from tandem.lockstep.cell import LockstepCell
from tandem.lockstep.simulation import Lockstep
from tandem.task.loop import Decision, PrimitiveRecord, TaskLoop, judge
from tandem.task.model import TaskModel, park_robots


@dataclass(frozen=True)
class RunResult:
    """One run of the task.

    Attributes:
        run: run index.
        success: goal reached within tolerance with no obstacle contact.
        outcome: `goal`, `missed_goal` (tracker done but the true pose is off), `stuck: …`, `primitive_limit`.
        final_error_m, final_error_deg: true final pose against the goal.
        obstacle_contact: the part or a robot touched an obstacle or wall at some tick.
        primitives: the executed primitives.
        model_violations: primitives whose sensed outcome left their predicted box (grown by the sensing error).
        sim_time_s: simulated time.
        max_force_N: largest robot–part contact force [N] (at most the bases' push limit).
        stall_steps: per robot, control periods it spent stalled (pushing at its limit, not advancing).
        events: counted events of the control stack and the world (`stall`: a base's onsets of stalling).
        trajectory: `(K, 3)` true part poses at every control tick.
        decisions: the task loop's decisions with their inputs (not in the JSON record).
    """

    run: int
    success: bool
    outcome: str
    final_error_m: float
    final_error_deg: float
    obstacle_contact: bool
    primitives: tuple[PrimitiveRecord, ...]
    model_violations: int
    sim_time_s: float
    max_force_N: float
    stall_steps: tuple[int, int]
    events: dict[str, int]
    trajectory: F64 = field(repr=False, compare=False)
    decisions: tuple[Decision, ...] = field(default=(), repr=False, compare=False)

    def to_json(self) -> dict[str, Any]:
        """JSON record."""
        return {
            "run": self.run,
            "success": self.success,
            "outcome": self.outcome,
            "final_error_m": self.final_error_m,
            "final_error_deg": self.final_error_deg,
            "obstacle_contact": self.obstacle_contact,
            "primitives": [p.to_json() for p in self.primitives],
            "model_violations": self.model_violations,
            "sim_time_s": self.sim_time_s,
            "max_force": self.max_force_N,
            "stall_steps": list(self.stall_steps),
            "events": self.events,
        }


def run_task(scenario: Scenario, model: TaskModel, seed: int, run: int) -> RunResult:
    """One run of the task along the model's path (deterministic in seed and run)."""
    task = scenario.task
    if task is None or scenario.workspace is None:
        msg = f"scenario {scenario.name!r} has no task or workspace"
        raise PlanningError(msg)
    part = PartGeometry.from_spec(scenario.part)
    checker = WorkspaceChecker(scenario.workspace)
    generators = run_generators([seed, run, 7])
    start = task.start
    robots = park_robots(scenario, part, start, checker, generators[2])
    sim = simulated_cell(scenario, part, seed, generators, start, robots)
    world = sim.world
    lockstep = Lockstep(scenario, world, sim.tracker, sim.delay)
    cell = LockstepCell(lockstep, checker, part)
    result = TaskLoop(scenario, model, cell).run()
    verdict = judge(task, result.outcome, world.part_pose, cell.touched)
    events = Counter(e.kind for e in lockstep.events)
    return RunResult(
        run=run,
        success=verdict.success,
        outcome=verdict.outcome,
        final_error_m=verdict.final_error_m,
        final_error_deg=verdict.final_error_deg,
        obstacle_contact=cell.touched,
        primitives=tuple(result.primitives),
        model_violations=result.model_violations,
        sim_time_s=world.t_s,
        max_force_N=world.log.max_force_N,
        stall_steps=(world.log.stall_steps[0], world.log.stall_steps[1]),
        events=dict(sorted(events.items())),
        trajectory=np.array(cell.trajectory),
        decisions=tuple(result.decisions),
    )
