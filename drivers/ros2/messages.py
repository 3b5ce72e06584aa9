"""The ROS 2 messages a diff-drive base and a motion-capture system speak, as CDR bytes (`rosbags`' typestore).

Only what Tandem reads or writes is exposed, in SI units on the plane: a velocity command (`Twist`, or
`TwistStamped` with a stamp and a frame), the base's odometry (`Odometry`), a body's pose (`PoseStamped`) and the
transforms of `/tf` (`TFMessage`). Every message is serialised and parsed by `rosbags` (little-endian CDR with
its 4-byte encapsulation header, what rmw_zenoh and the DDS bridge carry); nothing is packed by hand here.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

from drivers.mocap import yaw_from_quaternion

TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
STRING = "std_msgs/msg/String"
NAMED_POSE_ARRAY = "motion_capture_tracking_interfaces/msg/NamedPoseArray"
PATH = "nav_msgs/msg/Path"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
KNOWN = (TWIST, TWIST_STAMPED, ODOMETRY, POSE_STAMPED, TF_MESSAGE, STRING, NAMED_POSE_ARRAY, PATH, MARKER_ARRAY)
"""The ROS 2 types Tandem reads or writes."""

NS = 1_000_000_000


class MessageFormatError(ValueError):
    """Bytes that are not a valid CDR message of the type expected."""


# motion_capture_tracking's messages (IMRCLab/motion_capture_tracking, motion_capture_tracking_interfaces/msg):
# not in the ROS 2 release, registered from their definitions.
_MOTION_CAPTURE_TRACKING = {
    "motion_capture_tracking_interfaces/msg/NamedPose": "string name\ngeometry_msgs/Pose pose\n",
    NAMED_POSE_ARRAY: "std_msgs/Header header\nNamedPose[] poses\n",
}


@functools.cache
def typestore() -> Any:
    """`rosbags`' typestore of ROS 2 Jazzy (the message definitions and their hashes of that release), with
    motion_capture_tracking's `NamedPose` and `NamedPoseArray` added."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for name, text in _MOTION_CAPTURE_TRACKING.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def type_hash(ros_type: str) -> str:
    """The REP-2011 hash of `ros_type` (`RIHS01_<64 hex>`), from its definition in the typestore."""
    digest: str = typestore().hash_rihs01(ros_type)
    return digest


def dds_type_name(ros_type: str) -> str:
    """`pkg/msg/Name` → `pkg::msg::dds_::Name_`, the type name rmw_zenoh puts in keys and tokens."""
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


@dataclass(frozen=True)
class PlanarPose:
    """A pose on the floor plane from a ROS 2 message.

    Attributes:
        t_ns: the message's stamp [ns since the epoch of its clock] (0 when unstamped).
        frame_id: the frame it is given in ("" when unstamped).
        x_m, y_m: position [m].
        yaw_rad: heading of the body's x axis projected on the plane [rad].
    """

    t_ns: int
    frame_id: str
    x_m: float
    y_m: float
    yaw_rad: float


@dataclass(frozen=True)
class PlanarOdometry:
    """A diff-drive controller's odometry on the plane.

    Attributes:
        pose: where the base integrates itself to be (in `pose.frame_id`, usually `odom`).
        child_frame_id: the base's frame (`base_link`).
        v_m_s: forward speed [m/s].
        omega_rad_s: turn rate [rad/s].
    """

    pose: PlanarPose
    child_frame_id: str
    v_m_s: float
    omega_rad_s: float


@dataclass(frozen=True)
class Transform:
    """One transform of `/tf` on the plane: `child` in `parent`."""

    parent: str
    child: str
    pose: PlanarPose


def _yaw(q: Any) -> float:
    return yaw_from_quaternion(float(q.w), float(q.x), float(q.y), float(q.z))


def _stamp(t_ns: int) -> Any:
    time_cls = typestore().types["builtin_interfaces/msg/Time"]
    return time_cls(sec=t_ns // NS, nanosec=t_ns % NS)


def _header(t_ns: int, frame_id: str) -> Any:
    return typestore().types["std_msgs/msg/Header"](stamp=_stamp(t_ns), frame_id=frame_id)


def _quaternion(yaw: float) -> Any:
    """A rotation by `yaw` about z."""
    half = 0.5 * yaw
    return typestore().types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(half), w=math.cos(half))


def _pose_msg(x: float, y: float, yaw: float) -> Any:
    t = typestore().types
    return t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=x, y=y, z=0.0), orientation=_quaternion(yaw)
    )


def _ns(stamp: Any) -> int:
    return int(stamp.sec) * NS + int(stamp.nanosec)


def _vector3(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Any:
    return typestore().types["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def _twist(v_m_s: float, omega_rad_s: float) -> Any:
    return typestore().types[TWIST](linear=_vector3(x=v_m_s), angular=_vector3(z=omega_rad_s))


def _decode(data: bytes | memoryview, ros_type: str) -> Any:
    try:
        return typestore().deserialize_cdr(data, ros_type)
    except Exception as err:  # rosbags raises its own and struct/index errors on short or garbled bytes
        msg = f"not a CDR {ros_type} ({len(data)} bytes): {type(err).__name__}: {err}"
        raise MessageFormatError(msg) from err


def encode_twist(v_m_s: float, omega_rad_s: float) -> bytes:
    """`geometry_msgs/msg/Twist`: forward speed on linear.x, turn rate on angular.z."""
    return bytes(typestore().serialize_cdr(_twist(v_m_s, omega_rad_s), TWIST))


def encode_twist_stamped(v_m_s: float, omega_rad_s: float, t_ns: int, frame_id: str) -> bytes:
    """`geometry_msgs/msg/TwistStamped` (what `diff_drive_controller` takes since Jazzy)."""
    ts = typestore()
    msg = ts.types[TWIST_STAMPED](header=_header(t_ns, frame_id), twist=_twist(v_m_s, omega_rad_s))
    return bytes(ts.serialize_cdr(msg, TWIST_STAMPED))


def decode_twist(data: bytes | memoryview, stamped: bool) -> tuple[int, float, float]:
    """(stamp [ns; 0 unstamped], forward speed [m/s], turn rate [rad/s]) of a Twist or TwistStamped.

    Raises:
        MessageFormatError: the bytes are not one.
    """
    msg = _decode(data, TWIST_STAMPED if stamped else TWIST)
    twist = msg.twist if stamped else msg
    t_ns = _ns(msg.header.stamp) if stamped else 0
    return t_ns, float(twist.linear.x), float(twist.angular.z)


def encode_odometry(odom: PlanarOdometry) -> bytes:
    """`nav_msgs/msg/Odometry` of a base on the plane (covariances zero)."""
    import numpy as np

    ts = typestore()
    p = odom.pose
    header = _header(p.t_ns, p.frame_id)
    pose_cov = ts.types["geometry_msgs/msg/PoseWithCovariance"](
        pose=_pose_msg(p.x_m, p.y_m, p.yaw_rad), covariance=np.zeros(36)
    )
    twist_cov = ts.types["geometry_msgs/msg/TwistWithCovariance"](
        twist=_twist(odom.v_m_s, odom.omega_rad_s), covariance=np.zeros(36)
    )
    msg = ts.types[ODOMETRY](header=header, child_frame_id=odom.child_frame_id, pose=pose_cov, twist=twist_cov)
    return bytes(ts.serialize_cdr(msg, ODOMETRY))


def decode_odometry(data: bytes | memoryview) -> PlanarOdometry:
    """The plane's part of a `nav_msgs/msg/Odometry`.

    Raises:
        MessageFormatError: the bytes are not one.
    """
    msg = _decode(data, ODOMETRY)
    pos, q = msg.pose.pose.position, msg.pose.pose.orientation
    pose = PlanarPose(_ns(msg.header.stamp), str(msg.header.frame_id), float(pos.x), float(pos.y), _yaw(q))
    return PlanarOdometry(
        pose, str(msg.child_frame_id), float(msg.twist.twist.linear.x), float(msg.twist.twist.angular.z)
    )


def encode_pose_stamped(pose: PlanarPose) -> bytes:
    """`geometry_msgs/msg/PoseStamped` of a planar pose (z = 0, rotation about z only)."""
    ts = typestore()
    msg = ts.types[POSE_STAMPED](
        header=_header(pose.t_ns, pose.frame_id), pose=_pose_msg(pose.x_m, pose.y_m, pose.yaw_rad)
    )
    return bytes(ts.serialize_cdr(msg, POSE_STAMPED))


def decode_pose_stamped(data: bytes | memoryview) -> PlanarPose:
    """The planar pose of a `geometry_msgs/msg/PoseStamped` (a tilted body keeps its heading).

    Raises:
        MessageFormatError: the bytes are not one.
    """
    msg = _decode(data, POSE_STAMPED)
    pos = msg.pose.position
    return PlanarPose(
        _ns(msg.header.stamp), str(msg.header.frame_id), float(pos.x), float(pos.y), _yaw(msg.pose.orientation)
    )


def encode_named_poses(t_ns: int, frame_id: str, poses: dict[str, tuple[float, float, float]]) -> bytes:
    """motion_capture_tracking's `NamedPoseArray` of planar poses (name → x, y, yaw)."""
    ts = typestore()
    named = ts.types["motion_capture_tracking_interfaces/msg/NamedPose"]
    out = [named(name=name, pose=_pose_msg(x, y, yaw)) for name, (x, y, yaw) in poses.items()]
    msg = ts.types[NAMED_POSE_ARRAY](header=_header(t_ns, frame_id), poses=out)
    return bytes(ts.serialize_cdr(msg, NAMED_POSE_ARRAY))


def decode_named_poses(data: bytes | memoryview) -> tuple[int, str, dict[str, tuple[float, float, float]]]:
    """(stamp [ns], frame, name → planar pose) of a `NamedPoseArray`.

    Raises:
        MessageFormatError: the bytes are not one.
    """
    msg = _decode(data, NAMED_POSE_ARRAY)
    poses = {}
    for p in msg.poses:
        pos = p.pose.position
        poses[str(p.name)] = (float(pos.x), float(pos.y), _yaw(p.pose.orientation))
    return _ns(msg.header.stamp), str(msg.header.frame_id), poses


def encode_string(text: str) -> bytes:
    """`std_msgs/msg/String`."""
    ts = typestore()
    return bytes(ts.serialize_cdr(ts.types[STRING](data=text), STRING))


def decode_string(data: bytes | memoryview) -> str:
    """The text of a `std_msgs/msg/String`.

    Raises:
        MessageFormatError: the bytes are not one.
    """
    return str(_decode(data, STRING).data)


def encode_path(t_ns: int, frame_id: str, poses: list[tuple[float, float, float]]) -> bytes:
    """`nav_msgs/msg/Path` through planar poses (x, y, yaw), every pose stamped `t_ns`."""
    ts = typestore()
    t = ts.types
    header = _header(t_ns, frame_id)
    stamped = [t[POSE_STAMPED](header=header, pose=_pose_msg(*p)) for p in poses]
    return bytes(ts.serialize_cdr(t[PATH](header=header, poses=stamped), PATH))


def decode_path(data: bytes | memoryview) -> tuple[str, list[tuple[float, float, float]]]:
    """(frame, planar poses) of a `nav_msgs/msg/Path`.

    Raises:
        MessageFormatError: the bytes are not one.
    """
    msg = _decode(data, PATH)
    poses = [(float(p.pose.position.x), float(p.pose.position.y), _yaw(p.pose.orientation)) for p in msg.poses]
    return str(msg.header.frame_id), poses


@dataclass(frozen=True)
class Outline:
    """A closed outline on the floor, drawn as one line-strip marker.

    Attributes:
        ns: the marker's namespace (`obstacles`, `workspace`, `part`).
        marker_id: its id within the namespace.
        points: its vertices (x, y) [m], not repeated at the end.
        rgba: its colour, 0…1 each.
    """

    ns: str
    marker_id: int
    points: tuple[tuple[float, float], ...]
    rgba: tuple[float, float, float, float]


def encode_outlines(t_ns: int, frame_id: str, outlines: list[Outline], width_m: float = 0.02) -> bytes:
    """`visualization_msgs/msg/MarkerArray` of closed line strips (RViz and Foxglove draw them)."""
    import numpy as np

    ts = typestore()
    t = ts.types
    header = _header(t_ns, frame_id)
    point = t["geometry_msgs/msg/Point"]
    marker_cls = t["visualization_msgs/msg/Marker"]
    markers = []
    for o in outlines:
        pts = [point(x=x, y=y, z=0.0) for x, y in (*o.points, o.points[0])]
        markers.append(
            marker_cls(
                header=header,
                ns=o.ns,
                id=o.marker_id,
                type=marker_cls.LINE_STRIP,
                action=marker_cls.ADD,
                pose=_pose_msg(0.0, 0.0, 0.0),
                scale=_vector3(width_m, 0.0, 0.0),
                color=t["std_msgs/msg/ColorRGBA"](r=o.rgba[0], g=o.rgba[1], b=o.rgba[2], a=o.rgba[3]),
                lifetime=t["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
                frame_locked=False,
                points=pts,
                colors=[],
                texture_resource="",
                texture=t["sensor_msgs/msg/CompressedImage"](header=header, format="", data=np.zeros(0, np.uint8)),
                uv_coordinates=[],
                text="",
                mesh_resource="",
                mesh_file=t["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
                mesh_use_embedded_materials=False,
            )
        )
    return bytes(ts.serialize_cdr(t[MARKER_ARRAY](markers=markers), MARKER_ARRAY))


def decode_outlines(data: bytes | memoryview) -> list[tuple[str, int, list[tuple[float, float]]]]:
    """(namespace, id, points) of each marker of a `visualization_msgs/msg/MarkerArray`.

    Raises:
        MessageFormatError: the bytes are not one.
    """
    msg = _decode(data, MARKER_ARRAY)
    return [(str(m.ns), int(m.id), [(float(p.x), float(p.y)) for p in m.points]) for m in msg.markers]


def encode_tf(transforms: list[Transform]) -> bytes:
    """`tf2_msgs/msg/TFMessage` of planar transforms."""
    ts = typestore()
    out = []
    for tr in transforms:
        p = tr.pose
        transform = ts.types["geometry_msgs/msg/Transform"](
            translation=_vector3(p.x_m, p.y_m), rotation=_quaternion(p.yaw_rad)
        )
        out.append(
            ts.types["geometry_msgs/msg/TransformStamped"](
                header=_header(p.t_ns, tr.parent), child_frame_id=tr.child, transform=transform
            )
        )
    return bytes(ts.serialize_cdr(ts.types[TF_MESSAGE](transforms=out), TF_MESSAGE))


def decode_tf(data: bytes | memoryview) -> list[Transform]:
    """The planar transforms of a `tf2_msgs/msg/TFMessage`.

    Raises:
        MessageFormatError: the bytes are not one.
    """
    msg = _decode(data, TF_MESSAGE)
    out = []
    for t in msg.transforms:
        tr = t.transform.translation
        pose = PlanarPose(
            _ns(t.header.stamp), str(t.header.frame_id), float(tr.x), float(tr.y), _yaw(t.transform.rotation)
        )
        out.append(Transform(str(t.header.frame_id), str(t.child_frame_id), pose))
    return out
