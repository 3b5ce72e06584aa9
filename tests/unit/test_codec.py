"""The bus codec: round trips, schemas, and rejection of everything a bad peer could send."""

from __future__ import annotations

import json
import math
from typing import Any

import pytest

from messages.codec import MAX_MESSAGE_BYTES, Decoder, MessageError, build, decode, encode, json_schema
from messages.control import Event, Schedule, Segment, SegmentKind, WheelCommand
from messages.keys import CellKeys
from messages.limits import max_bytes
from messages.registry import MESSAGE_TYPES
from messages.runtime import BaseState, BaseStatus, BodyState, Estimate, EStop, Plan, PlannedPush
from messages.scenario import Scenario
from messages.tracker import BodyPose, TrackerFrame
from tandem.config.scenario_file import load_scenario
from tandem.config.shipped import SHIPPED_DIR

FRAME = TrackerFrame(t_ns=123, seq=4, bodies=(BodyPose("part", 1.0, 2.0, 0.5), BodyPose("r1", -1.0, 0.25, 3.0)))
SCHEDULE = Schedule(
    "r1",
    "theta+",
    0.4,
    5_000_000_000,
    (
        Segment(SegmentKind.LINE, 0.0, 2.0, 1.0, 2.0, heading_rad=0.3, length_m=0.2, speed_m_s=0.1, accel_m_s2=0.5),
        Segment(SegmentKind.TURN, 2.0, 1.0, 1.2, 2.1, heading_rad=1.0, start_angle_rad=0.3),
    ),
)
ALL: list[Any] = [
    FRAME,
    SCHEDULE,
    WheelCommand("r2", 9, -0.1, 0.25, tick=True, frame_seq=12, schedule_t0_ns=5, reason="stale tracking"),
    Event(1, "executor.r1", "stale", "no fresh pose"),
    Estimate(7, (BodyState("part", 1.0, 2.0, 7.0, 0.0, 0.1, 0.0, 0.01, False),)),
    BaseStatus("r1", 8, BaseState.FOLLOWING, "", "x+", 10.5, 11.0, 100, 2, 0, 1, 500, 0.4, 1.2, 3.5, 0),
    EStop(0, "cli", "operator"),
    Plan(3, "assembly", ((0.0, 0.0, 0.0), (1.0, 0.0, 0.5)), (PlannedPush("x+", 0.5, (0.0, 0.0, 0.0)),), 1.25),
]


@pytest.mark.parametrize("message", ALL, ids=lambda m: type(m).__name__)
def test_every_message_survives_a_round_trip(message: Any) -> None:
    wire = encode(message)
    assert decode(type(message), wire) == message
    obj = json.loads(wire)
    assert obj["type"] == type(message).__name__
    assert obj["version"] == type(message).VERSION


@pytest.mark.parametrize("message", ALL, ids=lambda m: type(m).__name__)
def test_the_schema_names_every_field_and_pins_type_and_version(message: Any) -> None:
    schema = json_schema(type(message))
    obj = json.loads(encode(message))
    assert set(schema["properties"]) == set(obj)
    assert schema["properties"]["type"] == {"const": type(message).__name__}
    assert schema["properties"]["version"] == {"const": type(message).VERSION}
    assert schema["additionalProperties"] is False


def _frame_obj() -> dict[str, object]:
    obj: dict[str, object] = json.loads(encode(FRAME))
    return obj


def test_a_version_1_or_2_tracker_frame_of_an_older_log_reads_with_latency_and_session_0() -> None:
    obj = _frame_obj()
    obj.update(version=2)
    del obj["session"]
    frame = decode(TrackerFrame, json.dumps(obj))
    assert frame == FRAME
    assert frame.session == 0
    obj.update(version=1)
    del obj["latency_ns"]
    frame = decode(TrackerFrame, json.dumps(obj))
    assert frame == FRAME
    assert frame.latency_ns == 0
    obj.update(version=0)
    with pytest.raises(MessageError, match="field 'version': expected 3, got 0"):
        decode(TrackerFrame, json.dumps(obj))


@pytest.mark.parametrize(
    ("mutate", "phrase"),
    [
        (lambda o: o.update(version=4), "field 'version': expected 3, got 4"),
        (lambda o: o.update(type="Schedule"), "field 'type': expected 'TrackerFrame'"),
        (lambda o: o.pop("seq"), "field 'seq': missing"),
        (lambda o: o.update(extra=1), "unknown field(s) extra"),
        (lambda o: o.update(seq=1.5), "field 'seq': expected an integer, got 1.5"),
        (lambda o: o.update(seq=True), "field 'seq': expected an integer, got True"),
        (lambda o: o["bodies"][0].update(x_m="1"), "field 'bodies[0].x_m': expected a number, got '1'"),
        (lambda o: o["bodies"][1].pop("theta_rad"), "field 'bodies[1].theta_rad': missing"),
        (lambda o: o.update(bodies={}), "field 'bodies': expected an array"),
    ],
    ids=["version", "type", "missing", "unknown", "float-for-int", "bool-for-int", "string", "nested", "shape"],
)
def test_a_malformed_message_is_rejected_with_its_field(mutate: Any, phrase: str) -> None:
    obj = _frame_obj()
    mutate(obj)
    with pytest.raises(MessageError) as caught:
        decode(TrackerFrame, json.dumps(obj))
    assert phrase in str(caught.value)


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity"])
def test_nan_and_infinities_are_rejected(token: str) -> None:
    wire = encode(FRAME).decode().replace('"x_m":1.0', f'"x_m":{token}')
    assert token in wire
    with pytest.raises(MessageError, match="not valid JSON"):
        decode(TrackerFrame, wire)


def test_a_huge_number_that_overflows_to_infinity_is_rejected() -> None:
    wire = encode(FRAME).decode().replace('"x_m":1.0', '"x_m":1e999')
    with pytest.raises(MessageError, match="expected a finite number"):
        decode(TrackerFrame, wire)


def test_encoding_refuses_nan() -> None:
    with pytest.raises(ValueError, match="Out of range float"):
        encode(WheelCommand("r1", 0, math.nan, 0.0))


def test_an_enum_field_names_the_allowed_values() -> None:
    obj = json.loads(encode(ALL[5]))
    obj["state"] = "flying"
    with pytest.raises(MessageError, match="expected one of 'starting', 'idle'"):
        decode(BaseStatus, json.dumps(obj))


def test_the_decoder_counts_rejections_by_kind_and_never_raises() -> None:
    seen: list[str] = []
    dec = Decoder(TrackerFrame, on_reject=lambda e: seen.append(e.field))
    bad_version = json.dumps({**_frame_obj(), "version": 9})
    results = [dec(encode(FRAME)), dec(b"{not json"), dec(b"\xff\xfe"), dec(bad_version), dec(b'{"type": 3}')]
    assert results[0] == FRAME
    assert results[1:] == [None, None, None, None]
    assert dec.accepted == 1
    assert dict(dec.rejected) == {"json": 2, "version": 1, "type": 1}
    assert seen == ["", "", "version", "type"]


def test_keys_follow_the_layout_and_refuse_wildcards() -> None:
    keys = CellKeys("lab1")
    assert keys.tracker_frame == "tandem/lab1/tracker/frame"
    assert keys.robot("r2", "schedule") == "tandem/lab1/robot/r2/schedule"
    assert keys.all == "tandem/lab1/**"
    with pytest.raises(ValueError, match="one key chunk"):
        CellKeys("lab/1")
    with pytest.raises(ValueError, match="one key chunk"):
        keys.robot("*", "cmd")


def test_every_registered_type_is_a_versioned_frozen_message() -> None:
    for name, cls in MESSAGE_TYPES.items():
        assert cls.__name__ == name
        assert isinstance(cls.VERSION, int)
        assert cls.__dataclass_params__.frozen, name
        assert json_schema(cls)["title"] == name


def test_a_scenario_survives_the_manifest_round_trip() -> None:
    # The run manifest stores the resolved scenario as JSON; replay rebuilds it with the same codec.
    scenario = load_scenario(SHIPPED_DIR / "lab_hardware.toml")
    assert build(Scenario, json.loads(json.dumps(scenario.to_dict()))) == scenario


def test_deeply_nested_arrays_and_oversized_payloads_are_rejected_and_counted() -> None:
    dec = Decoder(TrackerFrame, max_bytes=MAX_MESSAGE_BYTES)  # the bus-wide ceiling, above the frame's own cap
    assert dec(b"[" * 100_000) is None  # json.loads would raise RecursionError past the decoder
    assert dec(b"[" * 1000) is None
    with pytest.raises(MessageError, match=r"nested too deeply"):
        decode(TrackerFrame, b"[" * 100_000)
    assert dec(b" " * (MAX_MESSAGE_BYTES + 1)) is None  # refused unread
    good = encode(TrackerFrame(t_ns=1, seq=1, bodies=(BodyPose("part", 0.0, 0.0, 0.0),)))
    assert dec(good) is not None
    assert dec.rejected == {"json": 2, "size": 1}
    assert dec.accepted == 1


def test_each_type_has_its_own_cap_far_above_its_honest_size() -> None:
    """Issue 25: a well-formed tracker frame of 17 KiB (hundreds of made-up bodies) is refused unread, as size."""
    dec = Decoder(TrackerFrame)
    assert dec.max_bytes == max_bytes("TrackerFrame") == 16 * 1024
    bodies = tuple(BodyPose(f"b{k}", 0.0, 0.0, 0.0) for k in range(400))
    big = encode(TrackerFrame(t_ns=1, seq=1, bodies=bodies))
    assert len(big) > 16 * 1024
    assert dec(big) is None
    assert dec.rejected == {"size": 1}
    assert dec(encode(FRAME)) == FRAME  # 0.1 kB: what a cell of three bodies sends
    assert Decoder(Schedule).max_bytes == 256 * 1024
