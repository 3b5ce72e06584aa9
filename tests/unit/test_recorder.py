"""The recorder on real MCAP files: channels by key and type, and the Foxglove poses it derives."""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import pytest
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from mcap.reader import make_reader
from mcap.writer import Writer

from logs import recorder
from logs.foxglove import WORLD, BodyViz, stamp
from logs.mcap_fast_writer import FastWriter
from logs.recorder import BATCH, Recorder
from messages.codec import encode
from messages.control import Event
from messages.tracker import BodyPose, TrackerFrame


def _fresh_pose(t_ns: int, x: float, y: float, theta: float) -> PoseInFrame:
    q = Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2.0), w=math.cos(theta / 2.0))
    return PoseInFrame(
        timestamp=stamp(t_ns), frame_id=WORLD, pose=Pose(position=Vector3(x=x, y=y, z=0.0), orientation=q)
    )


def test_reused_messages_serialize_as_freshly_built_ones() -> None:
    viz = BodyViz()
    frames = [
        (1_500_000_000, [("part", 1.0, 2.0, 0.3), ("r1", -0.5, 0.25, -2.0)]),
        (2_000_000_007, [("r1", 0.0, 0.0, 0.0)]),  # a body missing, zeros (proto3 omits them)
        (3_000_000_000, [("part", 4.0, 5.0, math.pi), ("r1", 1.0, 1.0, 1.0)]),
    ]
    for t_ns, bodies in frames:
        poses, transforms = viz.encode(t_ns, bodies)
        assert [name for name, _ in poses] == [b[0] for b in bodies]
        for (_, data), (_, x, y, th) in zip(poses, bodies, strict=True):
            assert data == _fresh_pose(t_ns, x, y, th).SerializeToString()
        expected = FrameTransforms(
            transforms=[
                FrameTransform(
                    timestamp=stamp(t_ns),
                    parent_frame_id=WORLD,
                    child_frame_id=name,
                    translation=Vector3(x=x, y=y, z=0.0),
                    rotation=Quaternion(z=math.sin(th / 2.0), w=math.cos(th / 2.0)),
                )
                for name, x, y, th in bodies
            ]
        )
        assert transforms == expected.SerializeToString()


def test_channels_follow_key_and_type_and_poses_come_from_one_frame_in_ten(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    rec = Recorder(path, {"test": True}, viz_every=10)
    key = "tandem/t/tracker/frame"
    for k in range(25):
        frame = TrackerFrame(k * 10_000_000, k, (BodyPose("part", 0.1 * k, 1.0, 0.5), BodyPose("r1", 2.0, 3.0, -1.0)))
        rec.record(key, encode(frame), log_ns=1_000 + k)
    # The same key carrying another type, then garbage: each on its own channel, nothing lost.
    rec.record(key, encode(Event(5, "test", "odd", "an event on the frame key")), log_ns=2_000)
    rec.record(key, b'{"type":"TrackerFrameX","version":1}', log_ns=2_001)
    rec.record(key, b"\xff not json", log_ns=2_002)
    rec.close()

    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        assert summary.statistics is not None
        by_channel = {
            (
                c.topic,
                summary.schemas[c.schema_id].name if c.schema_id else "",
            ): summary.statistics.channel_message_counts[i]
            for i, c in summary.channels.items()
        }
        poses = [
            PoseInFrame.FromString(m.data)
            for _, c, m in reader.iter_messages(topics=["/viz/part/pose"])
            if c.topic == "/viz/part/pose"
        ]
    assert by_channel[(key, "tandem.TrackerFrame")] == 25
    assert by_channel[(key, "tandem.Event")] == 1
    assert by_channel[(key, "tandem.Unknown")] == 2
    assert by_channel[("/viz/part/pose", "foxglove.PoseInFrame")] == 3  # frames 0, 10, 20
    assert by_channel[("/viz/tf", "foxglove.FrameTransforms")] == 3
    assert by_channel[("/viz/log", "foxglove.Log")] == 1
    assert [round(p.pose.position.x, 9) for p in poses] == [0.0, 1.0, 2.0]
    assert poses[1].timestamp.seconds == 0
    assert poses[1].timestamp.nanos == 100_000_000
    assert rec.undecodable == 2


def test_every_message_lands_on_its_types_channel_across_batches_and_flushes(tmp_path: Path) -> None:
    # More messages than one drain batch, a chunk closed after every batch, and a key whose type changes back and
    # forth: the per-key route cache must follow every change and lose nothing.
    path = tmp_path / "run.mcap"
    rec = Recorder(path, {"test": True}, flush_period_s=0.0, viz_every=1)
    key = "tandem/t/mixed"
    sent: list[tuple[str, int]] = []
    for k in range(3 * BATCH + 7):
        if k % 5 == 4:
            payload = encode(Event(k, "test", "tick", f"event {k}"))
            schema = "tandem.Event"
        else:
            payload = encode(TrackerFrame(k, k, (BodyPose("part", 0.001 * k, 0.0, 0.0),)))
            schema = "tandem.TrackerFrame"
        rec.record(key, payload, log_ns=10 + k)
        sent.append((schema, 10 + k))
    rec.close()

    with path.open("rb") as f:
        reader = make_reader(f)
        got = [(s.name if s else "", m.log_time) for s, c, m in reader.iter_messages(topics=[key]) if c.topic == key]
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert summary.statistics is not None
    file_counts = Counter[str]()
    for cid, c in summary.channels.items():
        file_counts[c.topic] += summary.statistics.channel_message_counts.get(cid, 0)
    assert got == sent
    frames = sum(1 for schema, _ in sent if schema == "tandem.TrackerFrame")
    assert rec.counts == file_counts
    assert rec.counts[key] == len(sent)
    assert rec.counts["/viz/part/pose"] == rec.counts["/viz/tf"] == frames
    assert rec.counts["/viz/log"] == len(sent) - frames
    assert rec.undecodable == 0


def test_the_recorder_writes_what_the_stock_mcap_writer_would(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # The same input through the recorder with its fast writer and with mcap's stock one: the same file, byte for
    # byte (no timed flushes, so chunk boundaries depend on sizes only).
    def run(path: Path) -> Recorder:
        rec = Recorder(path, {"test": True}, flush_period_s=1e6, viz_every=2)
        for k in range(2 * BATCH + 3):
            frame = TrackerFrame(k * 10_000_000, k, (BodyPose("part", 0.01 * k, 1.0, 0.5), BodyPose("r1", 2.0, 3.0, 0)))
            rec.record("tandem/t/tracker/frame", encode(frame), log_ns=1_000 + k // 3)  # log time ties
            if k % 50 == 0:
                rec.record("tandem/t/events", encode(Event(k, "test", "tick", "x" * k)), log_ns=1_000 + k // 3)
        rec.record("tandem/t/raw", b"", log_ns=5_000)
        rec.close()
        return rec

    fast = run(tmp_path / "fast.mcap")
    assert isinstance(fast._writer, FastWriter)
    assert fast._writer.fast, fast._writer.fallback_reason
    monkeypatch.setattr(recorder, "FastWriter", Writer)
    stock = run(tmp_path / "stock.mcap")
    assert type(stock._writer) is Writer
    assert (tmp_path / "fast.mcap").read_bytes() == (tmp_path / "stock.mcap").read_bytes()
    assert fast.counts == stock.counts
