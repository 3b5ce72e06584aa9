"""Run logs in Rerun: a whole MCAP log exported to a `.rrd` recording, or a run recorded as it happens.

Everything is 2D in the world frame [m], on one timeline `cell_time`: the messages' own `t_ns` (the cell clock,
sim time in simulation), as a duration from the clock's zero. Entities:

- `world/workspace`, `world/obstacles`, `world/goal` (static): the workspace rectangle, the obstacle polygons
  and the part outline at the task's goal pose.
- `world/part`: the part outline at each tracked pose; `world/<robot>`: a disc of the robot radius, and
  `world/<robot>/heading` a radius-long heading line. Drawn at most `pose_rate_hz` (25 Hz) of cell time.
- `world/plan/path`: the planned COM path; `world/plan/boxes`: each planned push's predicted reachable COM box
  (`planner.bounds.reachable_box`, in the scenario's bounds form) placed at the push's start pose, the first
  `max_boxes` (100) pushes only.
- `primitives`: each schedule's start (t0) and planned end (t0 + duration) as text; `plots/<robot>/primitive`
  a 0/1 step over the same interval.
- `plots/<robot>/left`, `plots/<robot>/right`: the wheel commands sent [m/s].
- `events`: `Event`s (INFO), e-stops (WARN) and liveliness tokens appearing or vanishing (at the last cell
  time seen: tokens carry no time).
- `plots/<robot>/contact_normal`, `plots/<robot>/contact_tangential`: the simulated contact forces [N] (sim
  runs only: the sim cell publishes them; nothing measures them on hardware).

Estimates, base statuses and serial traffic are counted but not drawn; the Foxglove `/viz/...` channels are
skipped (they repeat the JSON ones).
"""

from __future__ import annotations

import json
import logging
import math
import shutil
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from mcap.records import Channel, Message, Metadata

from geometry.linalg import F64
from geometry.part import PartGeometry
from geometry.se2 import compose, to_world
from logs.reader import LogScan, records
from messages.codec import MessageError, build, from_dict
from messages.control import Event, Schedule, WheelCommand
from messages.keys import DEFAULT_ROBOT_IDS
from messages.registry import MESSAGE_TYPES
from messages.runtime import ContactForces, EStop, Liveliness, Plan
from messages.scenario import Scenario
from messages.tracker import BodyPose, TrackerFrame
from planner.bounds import reachable_box
from planner.errors import BoundsError
from planner.primitives import PrimitiveGeometry, scenario_primitive
from planner.tracking import box_corners

_log = logging.getLogger(__name__)

APPLICATION_ID = "tandem"
TIMELINE = "cell_time"
POSE_RATE_HZ = 25.0
MAX_BOXES = 100
_RESTART_NS = 1_000_000_000
DRAWN_TYPES = frozenset({"TrackerFrame", "WheelCommand", "Schedule", "Event", "EStop", "Liveliness", "Plan"})
"""The message types the sink draws; `export` counts the others without decoding them."""

_PART_COLOR = (70, 130, 230)
_ROBOT_COLORS = ((240, 140, 40), (60, 180, 90), (200, 60, 160), (150, 150, 60))
_WALL_COLOR = (140, 140, 140)
_GOAL_COLOR = (90, 200, 120)
_PATH_COLOR = (230, 200, 60)
_BOX_COLOR = (240, 120, 60)
# box_corners order: x0y0t0, x0y0t1, x0y1t0, x0y1t1, x1y0t0, … : the xy rectangle once round.
_RECTANGLE = (0, 4, 6, 2, 0)


def _at(t_ns: int) -> np.timedelta64:
    return np.timedelta64(int(t_ns), "ns")


def _closed(points: Sequence[Sequence[float]]) -> list[tuple[float, float]]:
    out = [(float(p[0]), float(p[1])) for p in points]
    return [*out, out[0]] if out else out


def _outline(vertices: F64, pose: tuple[float, float, float]) -> list[tuple[float, float]]:
    return _closed([to_world(pose, float(x), float(y)) for x, y in vertices])


def blueprint() -> rrb.Blueprint:
    """The default layout: the 2D world beside the wheel-command plots over the event log."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="world", name="cell"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="plots", name="wheel commands [m/s], primitives"),
                rrb.TextLogView(origin="/", contents=["events", "primitives"], name="events"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=False,
    )


class RerunSink:
    """Logs decoded bus messages into a Rerun recording; safe to call from several threads.

    The recording's sinks (file, viewer) are the caller's: see `live` and `export`. Without a scenario
    (`static_scene` not called yet) the part is drawn as a point, the robots as plain points, and no boxes.
    Rerun's time cursor (`set_time`) is per thread: every message sets it and logs under one lock.
    """

    def __init__(
        self,
        recording: rr.RecordingStream | None = None,
        *,
        pose_rate_hz: float = POSE_RATE_HZ,
        max_boxes: int = MAX_BOXES,
        columnar: bool = False,
    ) -> None:
        """Wrap `recording` (a new `tandem` one by default).

        Args:
            recording: where to log.
            pose_rate_hz: most poses drawn per second of cell time [Hz] (≤ 0: every frame).
            max_boxes: predicted boxes drawn per plan (the first pushes).
            columnar: keep the poses, wheel commands and primitive steps and send them as columns on `close()`
                (fast, for a whole log); otherwise each is logged as it comes (live).
        """
        self.recording = recording if recording is not None else rr.RecordingStream(APPLICATION_ID)
        self.counts: Counter[str] = Counter()
        """Messages received, by type name (`TrackerFrame` includes the frames not drawn)."""
        self.frames_drawn = 0
        self.boxes_drawn = 0
        self.boxes_failed = 0
        """Pushes whose box is undefined (`BoundsError`) or whose primitive the scenario lacks."""
        self.boxes_capped = 0
        """Pushes beyond `max_boxes`, not drawn."""
        self._period_ns = int(1e9 / pose_rate_hz) if pose_rate_hz > 0 else 0
        self._max_boxes = max_boxes
        self._columnar = columnar
        self._lock = threading.Lock()
        self._closed = False
        self._scenario: Scenario | None = None
        self._part: PartGeometry | None = None
        self._primitives: dict[str, PrimitiveGeometry] = {}
        self._last_drawn_ns: int | None = None
        self._t_ns = 0
        self._styled: set[tuple[str, str]] = set()
        self._robots: dict[str, int] = {}
        # (entity, kind) → (times [ns], values): what `close()` sends as columns.
        self._columns: dict[tuple[str, str], tuple[list[int], list[Any]]] = {}

    def static_scene(self, scenario: Scenario) -> None:
        """Log the workspace, obstacles and goal outline (static) and use `scenario` for what follows."""
        with self._lock:
            self._scenario = scenario
            self._part = PartGeometry.from_spec(scenario.part)
            self._primitives.clear()
            rec = self.recording
            ws = scenario.workspace
            if ws is not None:
                x0, y0, x1, y1 = ws.bounds_m
                rec.log(
                    "world/workspace",
                    rr.LineStrips2D([_closed([(x0, y0), (x1, y0), (x1, y1), (x0, y1)])], colors=[_WALL_COLOR]),
                    static=True,
                )
                if ws.obstacles:
                    rec.log(
                        "world/obstacles",
                        rr.LineStrips2D(
                            [_closed(o.vertices_m) for o in ws.obstacles],
                            colors=[_WALL_COLOR],
                            labels=[o.name for o in ws.obstacles],
                        ),
                        static=True,
                    )
            if scenario.task is not None:
                rec.log(
                    "world/goal",
                    rr.LineStrips2D([_outline(self._part.vertices, scenario.task.goal)], colors=[_GOAL_COLOR]),
                    static=True,
                )

    def throttled(self, t_ns: int) -> bool:
        """Whether a frame at `t_ns` would not be drawn (too soon after the last one drawn); if so it is counted.

        A reader of many frames can ask this first and skip decoding the frames that would not be drawn.
        """
        with self._lock:
            if self._closed or not self._skip(t_ns):
                return False
            self.counts["TrackerFrame"] += 1
            self._t_ns = max(self._t_ns, t_ns)
            return True

    def _skip(self, t_ns: int) -> bool:
        # Late frames (out of order) are skipped too; a clock that went back by more than a second restarted.
        last = self._last_drawn_ns
        return last is not None and -_RESTART_NS < t_ns - last < self._period_ns

    def on_message(self, msg: object) -> None:
        """Log one decoded message (any type of `messages.registry`; others are ignored)."""
        with self._lock:
            if self._closed:
                return
            self.counts[type(msg).__name__] += 1
            if isinstance(msg, TrackerFrame):
                self._t_ns = max(self._t_ns, msg.t_ns)
                if not self._skip(msg.t_ns):
                    self._frame(msg)
            elif isinstance(msg, WheelCommand):
                self._command(msg)
            elif isinstance(msg, Schedule):
                self._schedule(msg)
            elif isinstance(msg, Event):
                self._text("events", msg.t_ns, f"[{msg.source}] {msg.kind}: {msg.detail}", rr.TextLogLevel.INFO)
            elif isinstance(msg, EStop):
                self._text("events", msg.t_ns, f"[{msg.source}] e-stop: {msg.reason}", rr.TextLogLevel.WARN)
            elif isinstance(msg, Liveliness):
                level = rr.TextLogLevel.INFO if msg.alive else rr.TextLogLevel.WARN
                self._text("events", self._t_ns, f"{msg.key}: {'alive' if msg.alive else 'gone'}", level)
            elif isinstance(msg, Plan):
                self._plan(msg)
            elif isinstance(msg, ContactForces):
                self._forces(msg)

    def _style(self, entity: str, kind: str, style: Callable[[], rr.AsComponents]) -> None:
        """Log the constant look (colours, radii, names) of `entity` drawn as `kind` once, static."""
        if (entity, kind) not in self._styled:
            self._styled.add((entity, kind))
            self.recording.log(entity, style(), static=True)

    def _put(self, entity: str, kind: str, t_ns: int, value: Any) -> None:
        """One timed value of `entity`: a line strip, a point or a scalar (by `kind`)."""
        if self._columnar:
            times, values = self._columns.setdefault((entity, kind), ([], []))
            times.append(t_ns)
            values.append(value)
            return
        self.recording.set_time(TIMELINE, duration=_at(t_ns))
        if kind == "strip":
            self.recording.log(entity, rr.LineStrips2D.from_fields(strips=[value]))
        elif kind == "point":
            self.recording.log(entity, rr.Points2D.from_fields(positions=[value]))
        else:
            self.recording.log(entity, rr.Scalars(value))

    def _send_columns(self) -> None:
        for (entity, kind), (times, values) in self._columns.items():
            if not times:
                continue
            index = [rr.TimeColumn(TIMELINE, duration=np.array(times, dtype="timedelta64[ns]"))]
            if kind == "strip":
                columns = rr.LineStrips2D.columns(strips=values)
            elif kind == "point":
                columns = rr.Points2D.columns(positions=np.array(values, dtype=np.float64))
            else:
                columns = rr.Scalars.columns(scalars=np.array(values, dtype=np.float64))
            self.recording.send_columns(entity, indexes=index, columns=columns)
            times.clear()
            values.clear()

    def _frame(self, frame: TrackerFrame) -> None:
        radius = self._scenario.robot.radius_m if self._scenario is not None else None
        for body in frame.bodies:
            if body.name == "part":
                self._draw_part(frame.t_ns, body)
            else:
                self._draw_robot(frame.t_ns, body, radius)
        self._last_drawn_ns = frame.t_ns
        self.frames_drawn += 1

    def _draw_part(self, t_ns: int, body: BodyPose) -> None:
        pose = (body.x_m, body.y_m, body.theta_rad)
        if self._part is None:
            self._style("world/part", "point", lambda: rr.Points2D.from_fields(colors=[_PART_COLOR]))
            self._put("world/part", "point", t_ns, pose[:2])
            return
        self._style("world/part", "strip", lambda: rr.LineStrips2D.from_fields(colors=[_PART_COLOR]))
        self._put("world/part", "strip", t_ns, _outline(self._part.vertices, pose))

    def _draw_robot(self, t_ns: int, body: BodyPose, radius: float | None) -> None:
        entity = f"world/{body.name}"
        index = self._robots.setdefault(body.name, len(self._robots))
        color = _ROBOT_COLORS[index % len(_ROBOT_COLORS)]
        radii = None if radius is None else [radius]
        self._style(entity, "point", lambda: rr.Points2D.from_fields(radii=radii, colors=[color], labels=[body.name]))
        self._style(f"{entity}/heading", "strip", lambda: rr.LineStrips2D.from_fields(colors=[(20, 20, 20)]))
        centre = (body.x_m, body.y_m)
        length = radius if radius is not None else 0.1
        tip = (body.x_m + length * math.cos(body.theta_rad), body.y_m + length * math.sin(body.theta_rad))
        self._put(entity, "point", t_ns, centre)
        self._put(f"{entity}/heading", "strip", t_ns, [centre, tip])

    def _command(self, cmd: WheelCommand) -> None:
        for side, value in (("left", cmd.left_m_s), ("right", cmd.right_m_s)):
            entity = f"plots/{cmd.robot}/{side}"
            self._style(entity, "scalar", partial(rr.SeriesLines, names=[f"{cmd.robot} {side}"]))
            self._put(entity, "scalar", cmd.t_ns, value)

    def _forces(self, f: ContactForces) -> None:
        robots = self._scenario.robot_ids if self._scenario is not None else DEFAULT_ROBOT_IDS
        for j, robot in enumerate(robots):
            for kind, value in (("normal", f.normal_N[j]), ("tangential", f.tangential_N[j])):
                entity = f"plots/{robot}/contact_{kind}"
                self._style(entity, "scalar", partial(rr.SeriesLines, names=[f"{robot} contact {kind} [N]"]))
                self._put(entity, "scalar", f.t_ns, value)

    def _schedule(self, s: Schedule) -> None:
        end_ns = s.t0_ns + round(s.duration_s * 1e9)
        what = f"{s.robot} {s.primitive} d = {s.distance_m:.3f} m"
        self._text("primitives", s.t0_ns, f"start {what}, {s.duration_s:.2f} s", rr.TextLogLevel.INFO)
        self._text("primitives", end_ns, f"planned end {what}", rr.TextLogLevel.INFO)
        entity = f"plots/{s.robot}/primitive"
        self._style(entity, "scalar", lambda: rr.SeriesLines(names=[f"{s.robot} primitive"]))
        for t_ns, level in ((s.t0_ns - 1, 0.0), (s.t0_ns, 1.0), (end_ns, 1.0), (end_ns + 1, 0.0)):
            self._put(entity, "scalar", t_ns, level)

    def _text(self, entity: str, t_ns: int, text: str, level: rr.TextLogLevel) -> None:
        self.recording.set_time(TIMELINE, duration=_at(t_ns))
        self.recording.log(entity, rr.TextLog(text, level=level))

    def _box(self, primitive: str, distance_m: float, start: tuple[float, float, float]) -> list[tuple[float, float]]:
        """The push's predicted COM box in the world (closed); raises BoundsError or KeyError."""
        assert self._scenario is not None
        if primitive not in self._primitives:
            self._part, self._primitives[primitive] = scenario_primitive(self._scenario, primitive)
        assert self._part is not None
        box = reachable_box(
            self._scenario, self._part, self._primitives[primitive], distance_m, self._scenario.bounds.form
        )
        corners = box_corners(box)
        world = [compose(start, (float(c[0]), float(c[1]), float(c[2]))) for c in corners[list(_RECTANGLE)]]
        return [(x, y) for x, y, _ in world]

    def _plan(self, plan: Plan) -> None:
        rec = self.recording
        rec.set_time(TIMELINE, duration=_at(plan.t_ns))
        if plan.path:
            rec.log("world/plan/path", rr.LineStrips2D([[p[:2] for p in plan.path]], colors=[_PATH_COLOR]))
        if self._scenario is None:
            return
        strips: list[list[tuple[float, float]]] = []
        labels: list[str] = []
        for i, push in enumerate(plan.pushes):
            if i >= self._max_boxes:
                self.boxes_capped += 1
                continue
            try:
                strips.append(self._box(push.primitive, push.distance_m, push.start))
            except (BoundsError, KeyError) as err:
                self.boxes_failed += 1
                _log.debug("push %d (%s, d = %g m): no box: %s", i, push.primitive, push.distance_m, err)
                continue
            labels.append(f"{i}: {push.primitive} {push.distance_m:.2f} m")
        self.boxes_drawn += len(strips)
        rec.log("world/plan/boxes", rr.LineStrips2D(strips, colors=[_BOX_COLOR], labels=labels))

    def close(self) -> None:
        """Send what is kept for columns, flush and disconnect (the file is complete); ignore later messages."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._send_columns()
            self.recording.flush()
            self.recording.disconnect()


def live(rrd_path: Path, scenario: Scenario | None = None) -> RerunSink:
    """A sink recording a run into `rrd_path` as it happens: `on_message(msg)` from any thread, `close()` last.

    Everything is logged as it comes (Rerun's own `log_time` timeline, the wall clock, comes along); the file is
    streamed as it goes and complete after `close()`.
    """
    sink = RerunSink()
    rrd_path.parent.mkdir(parents=True, exist_ok=True)
    sink.recording.save(rrd_path, default_blueprint=blueprint())
    if scenario is not None:
        sink.static_scene(scenario)
    return sink


@dataclass
class ExportSummary:
    """What `export` read and wrote.

    Attributes:
        rrd: the recording written.
        frames: tracker frames read (drawn or not).
        frames_drawn: frames drawn (the pose rate limit).
        commands: wheel commands.
        events: `Event`s.
        counts: messages read, by type name.
        undecodable: JSON messages that do not decode as their type (of the types drawn; frames not drawn and
            the types not drawn are counted without being decoded).
        boxes_drawn, boxes_capped, boxes_failed: planned pushes' boxes drawn, left out beyond the cap, undefined.
        complete: the log ended with its footer.
        stopped_at: why reading stopped early ("" when the log is complete).
        seconds: wall time of the export [s].
    """

    rrd: Path
    frames: int
    frames_drawn: int
    commands: int
    events: int
    counts: dict[str, int] = field(default_factory=dict)
    undecodable: int = 0
    boxes_drawn: int = 0
    boxes_capped: int = 0
    boxes_failed: int = 0
    complete: bool = False
    stopped_at: str = ""
    seconds: float = 0.0

    def to_json(self) -> dict[str, Any]:
        """The `tandem inspect --json` object."""
        return {
            "rrd": str(self.rrd),
            "frames": self.frames,
            "commands": self.commands,
            "events": self.events,
            "complete": self.complete,
        }


def _scenario(scan: LogScan) -> Scenario | None:
    manifest = scan.metadata.get("manifest", {})
    if "scenario" not in manifest:
        return None
    try:
        scenario: Scenario = build(Scenario, manifest["scenario"])
    except MessageError as err:
        _log.warning("%s: the manifest's scenario does not load (%s): no outlines or boxes", scan.path, err)
        return None
    return scenario


def export(
    mcap_path: Path,
    rrd_path: Path,
    *,
    pose_rate_hz: float = POSE_RATE_HZ,
    max_boxes: int = MAX_BOXES,
) -> ExportSummary:
    """Write everything readable of the log `mcap_path` (complete or cut short) as the Rerun recording `rrd_path`.

    Args:
        mcap_path: the run log.
        rrd_path: the recording to write (replaced if it exists).
        pose_rate_hz: most poses drawn per second of cell time [Hz].
        max_boxes: predicted boxes drawn per plan.
    """
    wall0 = time.perf_counter()
    rec = rr.RecordingStream(APPLICATION_ID)
    rec.set_log_time_enabled(False)  # the export's wall clock means nothing; cell_time is the timeline
    rec.set_log_tick_enabled(False)
    rrd_path.parent.mkdir(parents=True, exist_ok=True)
    rec.save(rrd_path, default_blueprint=blueprint())
    sink = RerunSink(rec, pose_rate_hz=pose_rate_hz, max_boxes=max_boxes, columnar=True)
    scan = LogScan(mcap_path)
    topics: dict[int, str] = {}
    undrawn: Counter[str] = Counter()
    undecodable = 0
    scene = False
    for record in records(mcap_path, scan):
        if isinstance(record, Metadata) and record.name == "manifest" and not scene:
            scenario = _scenario(scan)
            if scenario is not None:
                sink.static_scene(scenario)
                scene = True
        elif isinstance(record, Channel):
            topics[record.id] = record.topic
        elif isinstance(record, Message) and topics.get(record.channel_id, "").startswith("tandem/"):
            try:
                raw = json.loads(record.data)
                kind = raw["type"]
                if kind not in DRAWN_TYPES:
                    undrawn[kind] += 1
                    continue
                cls = MESSAGE_TYPES[kind]
                if cls is TrackerFrame and sink.throttled(int(raw["t_ns"])):
                    continue
                sink.on_message(from_dict(cls, raw))
            except (ValueError, KeyError, TypeError, RecursionError):  # MessageError is a ValueError
                undecodable += 1
    sink.close()
    counts = dict(sink.counts + undrawn)
    return ExportSummary(
        rrd=rrd_path,
        frames=counts.get("TrackerFrame", 0),
        frames_drawn=sink.frames_drawn,
        commands=counts.get("WheelCommand", 0),
        events=counts.get("Event", 0),
        counts=counts,
        undecodable=undecodable,
        boxes_drawn=sink.boxes_drawn,
        boxes_capped=sink.boxes_capped,
        boxes_failed=sink.boxes_failed,
        complete=scan.complete,
        stopped_at=scan.stopped_at,
        seconds=time.perf_counter() - wall0,
    )


def viewer_command(rrd_path: Path) -> list[str]:
    """The command that opens the Rerun viewer on a recording (the `rerun` beside this Python, else on PATH).

    Raises:
        FileNotFoundError: no `rerun` executable.
    """
    beside = Path(sys.executable).parent / "rerun"
    exe = str(beside) if beside.is_file() else shutil.which("rerun")
    if exe is None:
        msg = "no `rerun` executable beside this Python or on PATH (pip install rerun-sdk)"
        raise FileNotFoundError(msg)
    return [exe, str(rrd_path)]


def open_viewer(rrd_path: Path) -> subprocess.Popen[bytes]:
    """Start the Rerun viewer on a finished recording, detached (its own session; it outlives us).

    Raises:
        FileNotFoundError: no `rerun` executable.
    """
    return subprocess.Popen(
        viewer_command(rrd_path),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
