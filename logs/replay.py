"""Replaying a run log: re-publication with the original timing, and deterministic re-execution.

Re-execution (`check`) rebuilds each robot's controller from the log alone: the resolved scenario from the
manifest, the tracker frames in sequence order, the robot's schedules, and for every control tick the recorded
command's inputs (the frame that triggered it, the schedule in effect, an external stop if there was one). Each
tick's wheel command is recomputed with the same estimator and executor code the daemon ran, quantised as the
base named in the log does (`drivers.registry`), and compared with the recorded one bit for bit.

The base of each robot is the `protocol` of its daemon's `BaseStatus`; a log from before that field (status
version 2) names it only in the manifest: the scenario's `[hardware].protocol` for a hardware run, and a
Create 2 for a sim run (the simulated backend emulates nothing else).

Recorded stop reasons (`messages.stop_reason`) are inputs as far as they came from outside the controller:
latched ones (e-stop, lost coordinator, scenario mismatch) are latched again; a team stop (partner lost during a
primitive) is imposed on exactly the ticks that recorded it, as it holds only until the next schedule.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap.records import Channel, Message

from drivers.registry import DEFAULT_PROTOCOL, UnknownProtocolError, base_class
from estimator.cell_estimator import CellEstimator, filter_limits, marker_offsets
from executor.robot_controller import RobotController, follower_gains
from logs.errors import ReplayError
from logs.reader import LogScan, records
from messages.codec import MessageError, build, from_dict
from messages.control import Schedule, WheelCommand
from messages.scenario import Scenario
from messages.stop_reason import StopReason
from messages.tracker import TrackerFrame

Quantizer = Callable[[float, float], tuple[float, float]]
"""(left, right) [m/s] → what the base sends for them [m/s]."""


@dataclass
class RecordedRun:
    """What re-execution needs from a log.

    Attributes:
        scenario: the resolved scenario of the manifest.
        frames: tracker frames by sequence number.
        schedules: robot → {t0_ns: schedule}.
        commands: robot → the recorded tick commands, in order.
        protocols: robot → the base protocol its daemon reported (robots absent: see `default_protocol`).
        default_protocol: the base of a robot whose daemon did not say (logs from before `BaseStatus` v3).
    """

    scenario: Scenario
    frames: dict[int, TrackerFrame] = field(default_factory=dict)
    schedules: dict[str, dict[int, Schedule]] = field(default_factory=dict)
    commands: dict[str, list[WheelCommand]] = field(default_factory=dict)
    protocols: dict[str, str] = field(default_factory=dict)
    default_protocol: str = DEFAULT_PROTOCOL

    def protocol(self, robot: str) -> str:
        """The base protocol that drove `robot`."""
        return self.protocols.get(robot, self.default_protocol)


def log_messages(path: Path) -> Iterator[tuple[str, int, bytes]]:
    """(topic, log time, payload) of every readable message, in file order."""
    scan = LogScan(path)
    topics: dict[int, str] = {}
    for record in records(path, scan):
        if isinstance(record, Channel):
            topics[record.id] = record.topic
        elif isinstance(record, Message) and record.channel_id in topics:
            yield topics[record.channel_id], record.log_time, record.data


def recorded_scenario(path: Path) -> tuple[Scenario, dict[str, Any]]:
    """The resolved scenario of a log's manifest, and the manifest.

    Raises:
        ReplayError: no manifest with a scenario, or one that does not load.
    """
    scan = LogScan(path)
    for _ in records(path, scan):
        pass
    manifest = scan.metadata.get("manifest", {})
    if "scenario" not in manifest:
        msg = f"{path}: no run manifest with the resolved scenario (metadata 'manifest')"
        raise ReplayError(msg)
    try:
        return build(Scenario, manifest["scenario"]), manifest
    except MessageError as err:
        msg = f"{path}: the manifest's scenario does not load: {err}"
        raise ReplayError(msg) from err


def load_run(path: Path) -> RecordedRun:
    """Read a log for re-execution.

    Raises:
        ReplayError: no manifest with a scenario.
    """
    scenario, manifest = recorded_scenario(path)
    run = RecordedRun(scenario, default_protocol=_manifest_protocol(manifest, scenario))
    for topic, _t, data in log_messages(path):
        if not topic.startswith("tandem/"):
            continue
        try:
            raw = json.loads(data)
        except (ValueError, RecursionError):  # garbage a peer sent, logged as it came (nested past the stack)
            continue
        kind = raw.get("type") if isinstance(raw, dict) else None
        try:
            if kind == "TrackerFrame":
                frame = from_dict(TrackerFrame, raw)
                run.frames.setdefault(frame.seq, frame)
            elif kind == "Schedule":
                s = from_dict(Schedule, raw)
                run.schedules.setdefault(s.robot, {})[s.t0_ns] = s
            elif kind == "WheelCommand":
                c = from_dict(WheelCommand, raw)
                if c.tick:
                    run.commands.setdefault(c.robot, []).append(c)
            elif kind == "BaseStatus":
                # Read raw, not decoded: a status of any version names its robot, and from v3 its base.
                robot, protocol = raw.get("robot"), raw.get("protocol")
                if isinstance(robot, str) and isinstance(protocol, str) and protocol:
                    run.protocols[robot] = protocol
        except MessageError:
            continue  # counted by the recorder already; not an input of any tick
    return run


def _manifest_protocol(manifest: dict[str, Any], scenario: Scenario) -> str:
    """The base protocol the manifest implies: the hardware section's on hardware, a Create 2 in simulation."""
    if manifest.get("backend") == "hardware" and scenario.hardware is not None:
        return scenario.hardware.protocol
    return DEFAULT_PROTOCOL


def quantizer(protocol: str) -> Quantizer:
    """How a base of `protocol` quantises a command (`DifferentialBase.quantize`).

    Raises:
        ReplayError: the protocol is not registered (a log from a build with another base type).
    """
    try:
        return base_class(protocol).quantize
    except UnknownProtocolError as err:
        msg = f"the log's base protocol cannot be re-quantised: {err}"
        raise ReplayError(msg) from err


@dataclass
class Divergence:
    """The first tick whose recomputed command differs from the recorded one."""

    robot: str
    frame_seq: int
    t_ns: int
    recorded: tuple[float, float]
    recomputed: tuple[float, float]


@dataclass
class CheckResult:
    """Outcome of re-execution.

    Attributes:
        ticks: ticks compared.
        diverged: ticks whose command differed.
        missing_inputs: ticks whose frame or schedule is not in the log (not compared).
        first: the first divergence.
        recorded_s: cell-clock span of the compared ticks [s].
        wall_s: re-execution time [s].
    """

    ticks: int = 0
    diverged: int = 0
    missing_inputs: int = 0
    first: Divergence | None = None
    recorded_s: float = 0.0
    wall_s: float = 0.0

    def to_json(self) -> dict[str, Any]:
        """The `--check --json` object."""
        first = None
        if self.first is not None:
            f = self.first
            first = {
                "robot": f.robot,
                "frame_seq": f.frame_seq,
                "t_ns": f.t_ns,
                "recorded": list(f.recorded),
                "recomputed": list(f.recomputed),
            }
        speed = self.recorded_s / self.wall_s if self.wall_s > 0 else None
        return {
            "ticks": self.ticks,
            "diverged": self.diverged,
            "missing_inputs": self.missing_inputs,
            "first_divergence": first,
            "recorded_s": self.recorded_s,
            "wall_s": self.wall_s,
            "speed_x": speed,
        }


def apply_recorded_stop(ctl: RobotController, reason: str) -> None:
    """Give the controller the external part of a tick's recorded stop reason, before re-executing the tick.

    Internal reasons (none, stale tracking, non-finite command) are recomputed, not applied. Latched ones, and a
    text no version sent (a latched stop is the safe reading of an unknown one), are latched as recorded. A team
    stop holds on exactly the ticks that recorded it.
    """
    kind = StopReason.of(reason)
    if kind is None or kind.latched:
        ctl.latch_stop(reason)
    ctl.impose_team_stop(kind is StopReason.PARTNER_LOST)


def check(run: RecordedRun, quantize: Quantizer | None = None) -> CheckResult:
    """Re-execute every recorded tick; see the module docstring.

    Args:
        run: the recorded inputs and commands.
        quantize: one quantiser for every robot; None (the default) quantises each robot through its base
            protocol as the log names it (`RecordedRun.protocol`).

    Raises:
        ReplayError: a robot's base protocol is not registered.
    """
    started = time.perf_counter()
    result = CheckResult()
    seqs = sorted(run.frames)
    t_lo, t_hi = None, None
    for robot, cmds in sorted(run.commands.items()):
        if not cmds:
            continue
        wire = quantize if quantize is not None else quantizer(run.protocol(robot))
        ctl = RobotController(robot, follower_gains(run.scenario, robot))
        est = CellEstimator((robot,), filter_limits(run.scenario), marker_offsets(run.scenario))
        by_seq = {c.frame_seq: c for c in cmds}
        schedules = run.schedules.get(robot, {})
        # The daemon's estimator saw frames from its first tick on (it ticks on the first frame it gets).
        first = cmds[0].frame_seq
        current_t0 = -1
        for seq in seqs:
            if seq < first:
                continue
            frame = run.frames[seq]
            est.update(frame)
            cmd = by_seq.get(seq)
            if cmd is None:
                continue
            if cmd.schedule_t0_ns != current_t0:
                sched = schedules.get(cmd.schedule_t0_ns)
                if cmd.schedule_t0_ns >= 0 and sched is None:
                    result.missing_inputs += 1
                    continue
                ctl.set_schedule(sched)
                current_t0 = cmd.schedule_t0_ns
            apply_recorded_stop(ctl, cmd.reason)
            out = ctl.tick(est.estimate(robot, frame.t_ns), frame.t_ns)
            again = wire(out.command.left_m_s, out.command.right_m_s)
            result.ticks += 1
            t_lo = frame.t_ns if t_lo is None else min(t_lo, frame.t_ns)
            t_hi = frame.t_ns if t_hi is None else max(t_hi, frame.t_ns)
            if again != (cmd.left_m_s, cmd.right_m_s):
                result.diverged += 1
                if result.first is None:
                    result.first = Divergence(robot, seq, frame.t_ns, (cmd.left_m_s, cmd.right_m_s), again)
        result.missing_inputs += sum(1 for c in cmds if c.frame_seq not in run.frames)
    result.wall_s = time.perf_counter() - started
    if t_lo is not None and t_hi is not None:
        result.recorded_s = (t_hi - t_lo) / 1e9
    return result


def republish(
    path: Path, publish: Callable[[str, bytes], None], rate: float = 1.0, sleep: Callable[[float], None] = time.sleep
) -> int:
    """Publish the log's bus messages again (not the visualization channels), `rate` × the original pace.

    Returns:
        Messages published.
    """
    if not rate > 0.0:
        msg = f"--rate must be > 0, got {rate}"
        raise ReplayError(msg)
    with path.open("rb") as f:
        reader = make_reader(f)
        ordered = list(reader.iter_messages(log_time_order=True)) if reader.get_summary() is not None else None
    if ordered is None:
        items = sorted(log_messages(path), key=lambda m: m[1])
    else:
        items = [(ch.topic, m.log_time, m.data) for _s, ch, m in ordered]
    sent = 0
    wall0 = time.monotonic()
    t0 = items[0][1] if items else 0
    for topic, t, data in items:
        if not topic.startswith("tandem/") or b'"Liveliness"' in data[:40]:  # tokens cannot be re-sent
            continue
        delay = (t - t0) / 1e9 / rate - (time.monotonic() - wall0)
        if delay > 0:
            sleep(delay)
        publish(topic, data)
        sent += 1
    return sent
