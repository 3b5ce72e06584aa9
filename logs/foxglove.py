"""Our messages as protobuf-encoded Foxglove well-known messages, for Foxglove and Rerun.

Rerun renders only the protobuf Foxglove schemas from an MCAP file (JSON channels show as raw bytes), so beside
every JSON channel the recorder writes these: a `foxglove.PoseInFrame` per tracked body, the bodies'
`foxglove.FrameTransforms` (world → part, r1, r2), the workspace, the part outline and the planned path as a
`foxglove.SceneUpdate`, and events as `foxglove.Log`. The poses are the tracker's (what the controller saw).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.Point3_pb2 import Point3
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp

from geometry.units import NS
from messages.control import Event

WORLD = "world"
_LEVELS = {"stop": Log.Level.WARNING, "abort": Log.Level.ERROR, "stale": Log.Level.WARNING}


def stamp(t_ns: int) -> Timestamp:
    """A protobuf timestamp [ns]."""
    return Timestamp(seconds=t_ns // NS, nanos=t_ns % NS)


Body = tuple[str, float, float, float]  # name, x [m], y [m], theta [rad]


class BodyViz:
    """Per-body `PoseInFrame`s and the `FrameTransforms` of a tracker frame, serialized.

    The messages are built once and refilled for every frame: building fresh nested protobuf messages (and a
    validated `TrackerFrame` to read them from) cost the recorder a third of its throughput. The bytes are those
    of freshly built messages.
    """

    def __init__(self) -> None:
        self._poses: dict[str, PoseInFrame] = {}
        self._transforms: dict[tuple[str, ...], FrameTransforms] = {}

    def encode(self, t_ns: int, bodies: Sequence[Body]) -> tuple[list[tuple[str, bytes]], bytes]:
        """(body name, serialized pose) for every body, and the serialized world → body transforms."""
        seconds, nanos = divmod(t_ns, NS)
        names = tuple(b[0] for b in bodies)
        tf = self._transforms.get(names)
        if tf is None:
            tf = FrameTransforms(
                transforms=[FrameTransform(parent_frame_id=WORLD, child_frame_id=name) for name in names]
            )
            if len(self._transforms) < 64:  # a few sets of visible bodies in practice; never unbounded
                self._transforms[names] = tf
        poses = []
        for (name, x, y, theta), t in zip(bodies, tf.transforms, strict=True):
            qz, qw = math.sin(theta / 2.0), math.cos(theta / 2.0)
            m = self._poses.get(name)
            if m is None:
                m = self._poses[name] = PoseInFrame(frame_id=WORLD)
            m.timestamp.seconds, m.timestamp.nanos = seconds, nanos
            m.pose.position.x, m.pose.position.y = x, y
            m.pose.orientation.z, m.pose.orientation.w = qz, qw
            poses.append((name, m.SerializeToString()))
            t.timestamp.seconds, t.timestamp.nanos = seconds, nanos
            t.translation.x, t.translation.y = x, y
            t.rotation.z, t.rotation.w = qz, qw
        return poses, tf.SerializeToString()


def frame_bodies(raw: dict[str, Any]) -> tuple[int, list[Body]]:
    """Time and bodies of a tracker frame's JSON object, without building the message.

    Raises:
        KeyError, TypeError, ValueError: not a tracker frame.
    """
    bodies = [(str(b["name"]), float(b["x_m"]), float(b["y_m"]), float(b["theta_rad"])) for b in raw["bodies"]]
    return int(raw["t_ns"]), bodies


def log(event: Event) -> Log:
    """An event as a log line."""
    return Log(
        timestamp=stamp(event.t_ns),
        level=_LEVELS.get(event.kind, Log.Level.INFO),
        message=f"{event.kind}: {event.detail}",
        name=event.source,
    )


def _line(points: Iterable[Sequence[float]], rgba: tuple[float, float, float, float], loop: bool) -> LinePrimitive:
    return LinePrimitive(
        type=LinePrimitive.Type.LINE_LOOP if loop else LinePrimitive.Type.LINE_STRIP,
        pose=Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=Quaternion(w=1.0)),
        thickness=0.02,
        points=[Point3(x=float(p[0]), y=float(p[1]), z=0.0) for p in points],
        color=Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
    )


def scene(
    t_ns: int,
    bounds: tuple[float, float, float, float] | None,
    obstacles: Sequence[Sequence[Sequence[float]]],
    path: Sequence[Sequence[float]],
    part_outline: Sequence[Sequence[float]],
    robots: Sequence[tuple[str, float]] = (),
) -> SceneUpdate:
    """Workspace walls, obstacles, the planned path (world frame), the part outline (in the `part` frame) and each
    robot's disk (`robots`: its frame and radius [m], drawn in its own frame)."""
    walls = []
    if bounds is not None:
        x0, y0, x1, y1 = bounds
        walls.append(_line([(x0, y0), (x1, y0), (x1, y1), (x0, y1)], (0.1, 0.1, 0.1, 1.0), loop=True))
    walls += [_line(o, (0.45, 0.45, 0.45, 1.0), loop=True) for o in obstacles]
    world = SceneEntity(
        timestamp=stamp(t_ns),
        frame_id=WORLD,
        id="workspace",
        lines=[*walls, _line([(p[0], p[1]) for p in path], (0.12, 0.47, 0.71, 1.0), loop=False)],
    )
    part = SceneEntity(
        timestamp=stamp(t_ns),
        frame_id="part",
        id="part_outline",
        frame_locked=True,
        lines=[_line(part_outline, (0.17, 0.63, 0.17, 1.0), loop=True)],
    )
    disks = [
        SceneEntity(
            timestamp=stamp(t_ns),
            frame_id=name,
            id=f"{name}_disk",
            frame_locked=True,
            lines=[
                _line(
                    [(radius * math.cos(a), radius * math.sin(a)) for a in (2 * math.pi * k / 24 for k in range(24))]
                    + [(0.0, 0.0), (radius, 0.0)],
                    (0.85, 0.33, 0.1, 1.0),
                    loop=False,
                )
            ],
        )
        for name, radius in robots
    ]
    return SceneUpdate(entities=[world, part, *disks])
