"""The ROS 2 wire against sources outside this code: no ROS here, so every byte and string is pinned.

- the RIHS01 hash of std_msgs/msg/String, the data key and the liveliness tokens: rmw_zenoh's design document
  (docs/design.md: `0/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c…`, the listener's NN token, the talker's
  MP token with depth 7);
- the hash of geometry_msgs/msg/Twist: what `ros2 topic info -v /turtle1/cmd_vel` prints in the ROS 2 Jazzy
  tutorials; the other four as `rosbags` computes them from Jazzy's definitions, pinned so a change shows;
- the CDR bytes of a Twist: packed here by hand with `struct` (the encapsulation header, then six doubles);
- the attachment: 33 bytes, int64 sequence and timestamp little-endian, a length byte 16, the GID.
"""

from __future__ import annotations

import math
import struct

import pytest

from drivers.ros2.bridge import bridge_key
from drivers.ros2.messages import (
    ODOMETRY,
    POSE_STAMPED,
    STRING,
    TF_MESSAGE,
    TWIST,
    TWIST_STAMPED,
    MessageFormatError,
    PlanarOdometry,
    PlanarPose,
    Transform,
    dds_type_name,
    decode_odometry,
    decode_pose_stamped,
    decode_tf,
    decode_twist,
    encode_odometry,
    encode_pose_stamped,
    encode_tf,
    encode_twist,
    encode_twist_stamped,
    type_hash,
)
from drivers.ros2.rmw_zenoh import (
    ATTACHMENT_BYTES,
    Attachment,
    AttachmentError,
    Node,
    Reliability,
    gid_of,
    mangle,
    qos_chunk,
    topic_key,
)

STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"


def test_the_string_hash_and_key_are_the_design_documents() -> None:
    assert type_hash(STRING) == STRING_HASH
    assert dds_type_name(STRING) == "std_msgs::msg::dds_::String_"
    assert topic_key(0, "/chatter", STRING) == f"0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    assert topic_key(3, "/r1/cmd_vel", TWIST).startswith("3/r1/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_")
    with pytest.raises(ValueError, match="has no name"):
        topic_key(0, "/", STRING)


@pytest.mark.parametrize(
    ("ros_type", "digest"),
    [
        (TWIST, "9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"),  # `ros2 topic info -v`
        (TWIST_STAMPED, "5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64"),
        (POSE_STAMPED, "10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"),
        (ODOMETRY, "3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"),
        (TF_MESSAGE, "e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"),
    ],
)
def test_the_hashes_of_the_types_tandem_speaks_are_pinned(ros_type: str, digest: str) -> None:
    assert type_hash(ros_type) == f"RIHS01_{digest}"


def test_a_twist_is_the_cdr_bytes_packed_by_hand() -> None:
    # CDR little-endian encapsulation (0x00 0x01, options 0x00 0x00), then linear x y z and angular x y z.
    by_hand = bytes([0x00, 0x01, 0x00, 0x00]) + struct.pack("<6d", 0.25, 0.0, 0.0, 0.0, 0.0, -0.5)
    assert encode_twist(0.25, -0.5) == by_hand
    assert len(by_hand) == 52
    assert decode_twist(by_hand, stamped=False) == (0, 0.25, -0.5)


def test_stamped_and_planar_messages_round_trip() -> None:
    t_ns = 1_766_400_000_123_456_789
    assert decode_twist(encode_twist_stamped(0.1, 0.2, t_ns, "base_link"), stamped=True) == (t_ns, 0.1, 0.2)
    pose = PlanarPose(t_ns, "world", 1.5, -2.25, 2.5)
    back = decode_pose_stamped(encode_pose_stamped(pose))
    assert (back.t_ns, back.frame_id, back.x_m, back.y_m) == (t_ns, "world", 1.5, -2.25)
    assert back.yaw_rad == pytest.approx(2.5, abs=1e-12)
    odom = PlanarOdometry(PlanarPose(t_ns, "odom", 0.3, 0.4, -1.0), "base_link", 0.12, -0.3)
    got = decode_odometry(encode_odometry(odom))
    assert (got.child_frame_id, got.v_m_s, got.omega_rad_s) == ("base_link", 0.12, -0.3)
    assert got.pose.yaw_rad == pytest.approx(-1.0, abs=1e-12)
    tf = [Transform("world", "r1", PlanarPose(t_ns, "world", 1.0, 2.0, math.pi / 2))]
    (one,) = decode_tf(encode_tf(tf))
    assert (one.parent, one.child, one.pose.x_m, one.pose.y_m) == ("world", "r1", 1.0, 2.0)
    assert one.pose.yaw_rad == pytest.approx(math.pi / 2, abs=1e-12)


def test_garbage_is_a_format_error_naming_the_type() -> None:
    with pytest.raises(MessageFormatError, match="not a CDR nav_msgs/msg/Odometry"):
        decode_odometry(b"\x00\x01\x00\x00\x01")


def test_the_attachment_is_33_bytes_in_rmw_zenohs_layout() -> None:
    gid = bytes(range(0xE0, 0xF0))
    data = Attachment(42, 1_234_567, gid).encode()
    assert len(data) == ATTACHMENT_BYTES == 33
    assert data == (42).to_bytes(8, "little") + (1_234_567).to_bytes(8, "little") + bytes([16]) + gid
    assert Attachment.decode(data) == Attachment(42, 1_234_567, gid)
    with pytest.raises(AttachmentError, match="no attachment"):
        Attachment.decode(None)
    with pytest.raises(AttachmentError, match="33 bytes, got 32"):
        Attachment.decode(data[:-1])
    with pytest.raises(AttachmentError, match="GID length byte is 15"):
        Attachment.decode(data[:16] + bytes([15]) + data[17:])


def test_the_liveliness_tokens_are_the_design_documents() -> None:
    listener = Node(0, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "listener")
    assert listener.token() == "@ros2_lv/0/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
    assert listener.endpoint_token(False, 10, "/chatter", STRING, qos_chunk(10)) == (
        f"@ros2_lv/0/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/"
        f"{STRING_HASH}/::,10:,:,:,,"
    )
    talker = Node(0, "8b20917502ee955ac4476e0266340d5c", 0, "talker")
    assert talker.endpoint_token(True, 10, "/chatter", STRING, qos_chunk(7)) == (
        f"@ros2_lv/0/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/"
        f"{STRING_HASH}/::,7:,:,:,,"
    )
    assert qos_chunk(5, Reliability.BEST_EFFORT) == "2::,5:,:,:,,"
    assert mangle("/r1/cmd_vel") == "%r1%cmd_vel"
    assert mangle("/") == mangle("") == "%"
    gid = gid_of(talker.token())
    assert len(gid) == 16
    assert gid == gid_of(talker.token())
    assert gid != gid_of(listener.token())


def test_the_dds_bridge_routes_a_topic_on_its_name() -> None:
    assert bridge_key("/r1/cmd_vel") == "r1/cmd_vel"
    assert bridge_key("/odom", namespace="/robot2") == "robot2/odom"
    with pytest.raises(ValueError, match="has no name"):
        bridge_key("/")


def test_the_daemon_gives_a_ros2_base_the_scenarios_wheel_base() -> None:
    from tandem.cli.commands.daemon import base_port
    from tandem.config.scenario_file import load_scenario

    sc = load_scenario("assembly", ["calibration.r1.wheel_base_m=0.241"])
    assert base_port("ros2", "ros2:/r1?connect=tcp/10.0.0.5:7447", sc, "r1").endswith("&wheel_base_m=0.241")
    assert base_port("ros2", "ros2:/r2", sc, "r2") == "ros2:/r2?wheel_base_m=0.235"
    assert base_port("ros2", "ros2:/r2?wheel_base_m=0.3", sc, "r2") == "ros2:/r2?wheel_base_m=0.3"
    assert base_port("create2", "/dev/ttyUSB0", sc, "r1") == "/dev/ttyUSB0"
