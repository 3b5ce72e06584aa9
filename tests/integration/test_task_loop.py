"""One task loop, two cells: the lockstep world and the coordinator on a real Zenoh bus decide alike.

The tiny task runs in the lockstep world first; every decision it made is recorded with the sensed part pose
and the robots' poses it was made from. Then the coordinator runs the same task on a real router on loopback,
where a scripted tracker feeds it exactly those poses, step by step (moving the bodies smoothly from one
step's poses to the next while the schedules it receives run). The two decision sequences must agree. A cell
that decided on its own, or a loop that differed between the cells, would make them part ways.
"""

from __future__ import annotations

import functools
import math
import threading
import time
from collections.abc import Callable, Sequence

import pytest

from geometry.se2 import Pose, wrap_angle
from geometry.units import NS
from messages.control import Event, Schedule
from messages.keys import CellKeys
from messages.runtime import BaseState, BaseStatus
from messages.scenario import Scenario
from messages.stop_reason import StopReason
from messages.tracker import BodyPose, TrackerFrame
from tandem.bus.session import Bus, client, router
from tandem.cell.coordinator import Coordinator
from tandem.cli.run_status import EventTally
from tandem.lockstep.trials import run_task
from tandem.task.loop import Decision, LoopResult
from tandem.task.model import TaskModel
from tests.integration.waiting import wait_for

FRAME_DT_NS = 20_000_000  # the scripted tracker's frame period on the cell clock (50 Hz)


@pytest.fixture(scope="module")
def tiny(tiny_task: tuple[Scenario, TaskModel]) -> tuple[Scenario, TaskModel]:
    return tiny_task


def _lerp(a: Pose, b: Pose, u: float) -> Pose:
    return (a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1]), a[2] + u * wrap_angle(b[2] - a[2]))


class ScriptedTracker:
    """Publishes the poses behind decision k until the coordinator hands out schedules, then glides to k + 1."""

    def __init__(self, decisions: Sequence[Decision]) -> None:
        self.steps = [(d.sensed, d.robots[0], d.robots[1]) for d in decisions]
        self.k = 0
        self.glide: tuple[int, int] | None = None  # cell-time span of the move from step k-1 to step k
        self.t_ns = 0
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self._seen: dict[str, int] = {}

    def on_schedule(self, _key: str, sch: Schedule) -> None:
        with self.lock:
            self._seen[sch.robot] = sch.t0_ns
            if len(self._seen) == 2 and self.k + 1 >= len(self.steps):
                # The coordinator pushes where the lockstep stopped: go silent, so it aborts within a second.
                self.stop.set()
            elif len(self._seen) == 2:
                end = sch.t0_ns + round(sch.duration_s * NS)
                self.k += 1
                self.glide = (self.t_ns, max(end, self.t_ns + 1))
                self._seen.clear()

    def poses(self) -> tuple[Pose, Pose, Pose]:
        with self.lock:
            now = self.steps[self.k]
            if self.glide is None or self.t_ns >= self.glide[1]:
                return now
            u = (self.t_ns - self.glide[0]) / (self.glide[1] - self.glide[0])
            before = self.steps[self.k - 1]
            return (_lerp(before[0], now[0], u), _lerp(before[1], now[1], u), _lerp(before[2], now[2], u))

    def run(self, publish: object) -> None:
        seq = 0
        while not self.stop.is_set():
            with self.lock:
                self.t_ns += FRAME_DT_NS
                t = self.t_ns
            part, r1, r2 = self.poses()
            bodies = tuple(BodyPose(name, *pose) for name, pose in (("part", part), ("r1", r1), ("r2", r2)))
            publish(TrackerFrame(t, seq, bodies))  # type: ignore[operator]
            seq += 1
            time.sleep(0.001)


def _close(a: Pose, b: Pose) -> bool:
    # Poses reach the bus estimator through JSON and its own averaging and unwrapping: equal to a few ulps, and
    # headings equal modulo 2π (the lockstep estimator unwrapped through turns the scripted tracker never made).
    return (
        math.isclose(a[0], b[0], abs_tol=1e-9)
        and math.isclose(a[1], b[1], abs_tol=1e-9)
        and abs(wrap_angle(a[2] - b[2])) <= 1e-9
    )


def _same(a: Decision, b: Decision) -> bool:
    poses = _close(a.sensed, b.sensed) and all(_close(p, q) for p, q in zip(a.robots, b.robots, strict=True))
    same_push = (a.choice, a.mode) == (b.choice, b.mode)
    return poses and same_push and math.isclose(a.distance_m, b.distance_m, rel_tol=1e-9, abs_tol=1e-12)


def _run_coordinator(
    scenario: Scenario,
    model: TaskModel,
    keys: CellKeys,
    script: ScriptedTracker,
    on_schedule: Callable[[Bus, str, Schedule], None],
    on_hub: Callable[[Bus], None] | None = None,
    coordinators: list[Coordinator] | None = None,
) -> LoopResult:
    """Run a coordinator on a loopback router against `script`'s frames and two live robot tokens.

    `on_schedule(robots, key, schedule)` sees every robot's schedule on the robots' own session; `on_hub(hub)`
    may subscribe on the router's session first; the coordinator is appended to `coordinators`.
    """
    with router() as hub:
        robots = client(hub.locators())
        feeder = threading.Thread(target=script.run, args=(lambda f: robots.publish(keys.tracker_frame, f),))
        try:
            if on_hub is not None:
                on_hub(hub)
            coordinator = Coordinator(scenario, model, hub, keys)
            if coordinators is not None:
                coordinators.append(coordinator)
            coordinator.start()
            for rid in ("r1", "r2"):
                robots.declare_token(keys.robot(rid, "alive"))
                robots.subscribe(keys.robot(rid, "schedule"), Schedule, functools.partial(on_schedule, robots))
            feeder.start()
            return coordinator.run()
        finally:
            script.stop.set()
            if feeder.is_alive():
                feeder.join(timeout=5.0)
            robots.close()


@pytest.mark.timeout(240)
def test_the_coordinator_on_the_bus_makes_the_lockstep_decisions_from_the_same_poses(
    tiny: tuple[Scenario, TaskModel],
) -> None:
    scenario, model = tiny
    lockstep = run_task(scenario, model, seed=0, run=0)
    assert lockstep.outcome == "goal", lockstep.outcome
    assert len(lockstep.decisions) >= 2, "a task of one decision would not test the loop"
    assert lockstep.decisions[-1].choice == "done"

    script = ScriptedTracker(lockstep.decisions)
    result = _run_coordinator(scenario, model, CellKeys("loop"), script, lambda _bus, k, s: script.on_schedule(k, s))

    bus = result.decisions
    assert [d.choice for d in bus] == [d.choice for d in lockstep.decisions]
    diverged = [k for k, (a, b) in enumerate(zip(bus, lockstep.decisions, strict=True)) if not _same(a, b)]
    assert not diverged, f"decisions {diverged} differ: {bus[diverged[0]]} vs {lockstep.decisions[diverged[0]]}"
    assert result.outcome == "goal"
    assert len(result.primitives) == len(lockstep.primitives)


@pytest.mark.timeout(120)
def test_a_robot_stopped_for_its_lost_partner_aborts_the_task_as_the_partner_lost(
    tiny: tuple[Scenario, TaskModel],
) -> None:
    # r2 reports the stop its own partner watch made; r1's liveliness token never goes. The cause recorded is r1's
    # loss either way, so the outcome of a killed daemon does not depend on which of the two news arrives first.
    scenario, model = tiny
    lockstep = run_task(scenario, model, seed=0, run=0)
    keys = CellKeys("partner")
    script = ScriptedTracker(lockstep.decisions)

    def on_schedule(robots: Bus, _key: str, sch: Schedule) -> None:
        if sch.robot == "r2":
            status = BaseStatus(
                robot="r2",
                t_ns=script.t_ns,
                state=BaseState.STOPPED,
                reason=StopReason.PARTNER_LOST.value,
                primitive=sch.primitive,
                left_mm=0.0,
                right_mm=0.0,
                frames=0,
                checksum_errors=0,
                deadman_stops=0,
                reconnects=0,
                loop_ticks=0,
                loop_p50_ms=0.0,
                loop_p99_ms=0.0,
                loop_max_ms=0.0,
                loop_late=0,
            )
            robots.publish(keys.robot("r2", "status"), status)

    result = _run_coordinator(scenario, model, keys, script, on_schedule)
    assert result.outcome == "aborted: robot r1 lost", result.outcome


def _status(robot: str, t_ns: int, state: BaseState, reason: str, primitive: str, **figures: float) -> BaseStatus:
    fields: dict[str, float] = {
        "left_mm": 0.0, "right_mm": 0.0, "frames": 0, "checksum_errors": 0, "deadman_stops": 0, "reconnects": 0,
        "loop_ticks": 0, "loop_p50_ms": 0.0, "loop_p99_ms": 0.0, "loop_max_ms": 0.0, "loop_late": 0,
    }  # fmt: skip
    fields.update(figures)
    return BaseStatus(robot=robot, t_ns=t_ns, state=state, reason=reason, primitive=primitive, **fields)  # type: ignore[arg-type]


@pytest.mark.timeout(120)
def test_a_robot_speaks_only_for_itself_in_statuses_events_and_stops(tiny: tuple[Scenario, TaskModel]) -> None:
    """On its own keys r2 files a status naming r1 (made-up loop figures, dead-man stops), an event whose source
    says r1, then says it stopped for an e-stop from the coordinator that nobody sent. The status naming r1 is
    refused and counted under r2, the event is counted under r2, and the run's cause is r2's stop, quoting it."""
    scenario, model = tiny
    lockstep = run_task(scenario, model, seed=0, run=0)
    keys = CellKeys("claims")
    script = ScriptedTracker(lockstep.decisions)
    tally = EventTally()
    forged = "e-stop from coordinator: forged by r2"
    coordinators: list[Coordinator] = []

    def on_schedule(robots: Bus, _key: str, sch: Schedule) -> None:
        if sch.robot != "r2":
            return
        lie = _status("r1", script.t_ns, BaseState.FOLLOWING, "", sch.primitive, loop_ticks=999, deadman_stops=42)
        robots.publish(keys.robot("r2", "status"), lie)
        robots.publish(keys.events_from("r2"), Event(script.t_ns, "executor.r1", "speed_limit", "r2 speaking for r1"))
        time.sleep(0.2)
        robots.publish(keys.robot("r2", "status"), _status("r2", script.t_ns, BaseState.STOPPED, forged, sch.primitive))

    def attach(hub: Bus) -> None:
        tally.attach(hub, keys)

    result = _run_coordinator(scenario, model, keys, script, on_schedule, attach, coordinators)
    assert result.outcome == (
        f"aborted: robot r2 stopped for an e-stop that never reached the coordinator ({forged})"
    ), result.outcome
    (coordinator,) = coordinators
    assert "r1" not in coordinator.last_status  # nothing of r1's row came from r2
    assert coordinator.last_status["r2"].reason == forged
    assert coordinator.dropped() == {"speaks_for_other": {"r2": 1}}
    assert dict(tally.sources["speed_limit"]) == {"r2": 1}


@pytest.mark.timeout(60)
def test_a_frame_stamped_far_in_the_future_is_refused_and_the_clock_keeps_moving(
    tiny: tuple[Scenario, TaskModel],
) -> None:
    scenario, model = tiny
    keys = CellKeys("future")
    bodies = (BodyPose("part", 1.0, 1.0, 0.0), BodyPose("r1", 0.0, 0.0, 0.0), BodyPose("r2", 2.0, 0.0, 0.0))
    with router() as hub, client(hub.locators()) as tracker:
        coordinator = Coordinator(scenario, model, hub, keys)
        coordinator.start()

        def sent(frame: TrackerFrame) -> bool:
            tracker.publish(keys.tracker_frame, frame)
            return coordinator.now() == frame.t_ns

        assert wait_for(lambda: sent(TrackerFrame(NS, 1, bodies)))
        tracker.publish(keys.tracker_frame, TrackerFrame(NS + 3600 * NS, 2, bodies))  # an hour ahead
        later = TrackerFrame(NS + NS // 100, 3, bodies)
        assert wait_for(lambda: sent(later)), f"the cell clock is stuck at {coordinator.now()}"
        assert coordinator.rejected_frames == 1
        assert coordinator.estimator.estimate("part", later.t_ns) is not None
        coordinator.stop()
