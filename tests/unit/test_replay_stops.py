"""Replay re-execution against a recorded input sequence with every kind of stop, and the log's base protocol.

The "recording" below drives the controller as the daemon does (estimator fed every frame, a tick every
tracker/control-th frame, partner liveliness and e-stops as they come, the Create 2's quantisation on the
commands) around a unicycle that integrates what was sent. Replay must recompute every tick's command.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import pytest

from drivers.create2.driver import Create2Driver
from estimator.cell_estimator import CellEstimator, filter_limits
from executor.robot_controller import RobotController, follower_gains
from geometry.units import NS
from logs.errors import ReplayError
from logs.recorder import Recorder
from logs.replay import RecordedRun, check, load_run
from messages.codec import encode
from messages.control import Schedule, Segment, SegmentKind, WheelCommand
from messages.runtime import BaseState, BaseStatus
from messages.scenario import HardwareSpec, Scenario
from messages.stop_reason import StopReason, estop_reason
from messages.tracker import BodyPose, TrackerFrame
from tandem.config.scenario_file import load_scenario

REPO = Path(__file__).resolve().parents[2]
TINY = REPO / "tests" / "data" / "tiny_task.toml"
FRAME_NS = 10_000_000  # the tiny scenario's tracker: 100 Hz
ROBOT = "r1"


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario(TINY)


def line(t0_s: float, x_m: float, y_m: float, length_m: float = 0.3) -> Schedule:
    """0.3 m along +x at 0.1 m/s (0.2 m/s² ramps: 3.5 s) from (x, y), starting at t0."""
    duration_s = length_m / 0.1 + 0.1 / 0.2
    seg = Segment(SegmentKind.LINE, 0.0, duration_s, x_m, y_m, length_m=length_m, speed_m_s=0.1, accel_m_s2=0.2)
    return Schedule(ROBOT, "x+", length_m, round(t0_s * NS), (seg,))


def record(scenario: Scenario, end_s: float, inputs: dict[int, list[tuple[str, object]]]) -> RecordedRun:
    """Run the daemon's loop over a simulated robot; `inputs` maps frame numbers to what arrives before them.

    Input kinds: ("schedule", Schedule | a callable of the robot's pose giving one), ("partner", alive),
    ("estop", reason text).
    """
    ctl = RobotController(ROBOT, follower_gains(scenario))
    est = CellEstimator((ROBOT,), filter_limits(scenario))
    decimation = round(scenario.tracker.rate_hz / scenario.control.rate_hz)
    run = RecordedRun(scenario)
    x, y, theta = 1.0, 1.0, 0.0
    left = right = 0.0
    wheel_base = scenario.base.wheel_base_m
    for seq in range(round(end_s * NS / FRAME_NS)):
        t = seq * FRAME_NS
        for kind, value in inputs.get(seq, []):
            if kind == "schedule":
                sched = value(x, y) if callable(value) else value
                assert isinstance(sched, Schedule)
                ctl.set_schedule(sched)
                run.schedules.setdefault(ROBOT, {})[sched.t0_ns] = sched
            elif kind == "partner":
                ctl.partner(bool(value), t)
                if not value:
                    ctl.tick(est.estimate(ROBOT, t), t)  # the daemon acts at once (a stop outside a tick)
                    left = right = 0.0
            elif kind == "estop":
                ctl.latch_stop(str(value))
                left = right = 0.0
        frame = TrackerFrame(t, seq, (BodyPose(ROBOT, x, y, theta),))
        run.frames[seq] = frame
        est.update(frame)
        if seq % decimation == 0:
            out = ctl.tick(est.estimate(ROBOT, t), t)
            left, right = Create2Driver.quantize(out.command.left_m_s, out.command.right_m_s)
            t0 = ctl.schedule.t0_ns if ctl.schedule is not None else -1
            cmd = WheelCommand(ROBOT, t, left, right, True, seq, t0, out.reason)
            run.commands.setdefault(ROBOT, []).append(cmd)
        v, w = (left + right) / 2.0, (right - left) / wheel_base
        dt = FRAME_NS / NS
        x, y, theta = x + v * math.cos(theta) * dt, y + v * math.sin(theta) * dt, theta + w * dt
    return run


def frame_at(t_s: float) -> int:
    return round(t_s * NS / FRAME_NS)


def test_a_partner_lost_during_a_primitive_stops_that_primitive_only_and_replay_agrees(scenario: Scenario) -> None:
    inputs: dict[int, list[tuple[str, object]]] = {
        frame_at(0.1): [("schedule", line(0.5, 1.0, 1.0))],
        frame_at(1.5): [("partner", False)],  # during the first push: team stop
        frame_at(2.0): [("partner", True)],  # back, but the stop holds for this schedule
        frame_at(4.9): [("schedule", lambda x, y: line(5.0, x, y))],  # the next push clears it
    }
    run = record(scenario, 7.0, inputs)
    cmds = run.commands[ROBOT]
    team = [c for c in cmds if c.reason == StopReason.PARTNER_LOST]
    assert team, "the partner's loss stopped the robot"
    assert all((c.left_m_s, c.right_m_s) == (0.0, 0.0) for c in team)
    assert min(c.t_ns for c in team) == round(1.52 * NS)  # the first tick after the loss (ticks every 40 ms)
    assert max(c.t_ns for c in team) < round(4.9 * NS)
    after = [c for c in cmds if c.t_ns > round(5.5 * NS)]
    # A replay that latched the team stop (as it once did) would recompute zeros for all of these.
    assert sum(c.left_m_s > 0.05 for c in after) > 10
    result = check(run)
    assert result.ticks == len(cmds) == 175
    assert result.missing_inputs == 0
    assert result.diverged == 0, result.first


def test_an_estop_stays_latched_across_the_next_schedule_and_replay_agrees(scenario: Scenario) -> None:
    inputs: dict[int, list[tuple[str, object]]] = {
        frame_at(0.1): [("schedule", line(0.5, 1.0, 1.0))],
        frame_at(1.0): [("estop", estop_reason("cli", "operator"))],
        frame_at(2.0): [("schedule", lambda x, y: line(2.2, x, y))],
    }
    run = record(scenario, 4.0, inputs)
    cmds = run.commands[ROBOT]
    stopped = [c for c in cmds if c.t_ns >= NS]
    assert {c.reason for c in stopped} == {"e-stop from cli: operator"}
    assert all((c.left_m_s, c.right_m_s) == (0.0, 0.0) for c in stopped)
    assert any(c.left_m_s > 0.0 for c in cmds if c.t_ns < NS), "it moved before the e-stop"
    result = check(run)
    assert (result.ticks, result.diverged) == (len(cmds), 0)


def test_a_tick_with_a_wrong_team_stop_is_a_divergence(scenario: Scenario) -> None:
    inputs: dict[int, list[tuple[str, object]]] = {frame_at(0.1): [("schedule", line(0.5, 1.0, 1.0))]}
    run = record(scenario, 2.0, inputs)
    cmds = run.commands[ROBOT]
    k = next(i for i, c in enumerate(cmds) if c.left_m_s > 0.05)
    # The log says this tick was team-stopped but sent a moving command: the controller disagrees.
    cmds[k] = dataclasses.replace(cmds[k], reason=StopReason.PARTNER_LOST.value)
    result = check(run)
    assert result.diverged == 1
    assert result.first is not None
    assert result.first.frame_seq == cmds[k].frame_seq
    assert result.first.recomputed == (0.0, 0.0)


def _write_log(path: Path, scenario: Scenario, backend: str, statuses: list[bytes]) -> None:
    rec = Recorder(path, {"backend": backend, "scenario": scenario.to_dict()})
    try:
        for k, payload in enumerate(statuses):
            rec.record(f"tandem/t/robot/r{k + 1}/status", payload, log_ns=k + 1)
    finally:
        rec.close()


def _status(robot: str, protocol: str) -> BaseStatus:
    return BaseStatus(robot, 0, BaseState.IDLE, "", "", 0.0, 0.0, 0, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0, protocol)


def test_replay_takes_each_robots_base_from_its_status_and_falls_back_to_the_manifest(
    scenario: Scenario, tmp_path: Path
) -> None:
    v2 = json.loads(encode(_status("r2", "")))
    del v2["protocol"]
    v2["version"] = 2  # a status from before the field
    _write_log(tmp_path / "sim.mcap", scenario, "sim", [encode(_status("r1", "create2")), json.dumps(v2).encode()])
    run = load_run(tmp_path / "sim.mcap")
    assert run.protocols == {"r1": "create2"}
    assert (run.protocol("r1"), run.protocol("r2")) == ("create2", "create2")
    # On hardware the scenario names the base of the daemons it started.
    other = dataclasses.replace(scenario, hardware=HardwareSpec(protocol="roomba9000"))
    _write_log(tmp_path / "hw.mcap", other, "hardware", [json.dumps(v2).encode()])
    run = load_run(tmp_path / "hw.mcap")
    assert run.protocol("r2") == "roomba9000"


def test_replay_refuses_a_base_it_cannot_quantise_for(scenario: Scenario) -> None:
    run = record(scenario, 1.0, {frame_at(0.1): [("schedule", line(0.5, 1.0, 1.0))]})
    run.protocols[ROBOT] = "roomba9000"
    with pytest.raises(ReplayError, match=r"unknown base protocol 'roomba9000'; choose from: create2"):
        check(run)
