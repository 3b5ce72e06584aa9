"""Property tests of every parser that takes outside input: whatever the bytes, only the documented error.

hypothesis generates the inputs (random, then shrunk to the smallest that fails). Each parser may accept its
input or refuse it with its own error type (`MessageError`, `ScenarioError`, `UsageError`, `NotMcapError`);
any other exception, a hang or a crash is a bug. The stream parser never raises at all and accounts for every
byte it is fed.
"""

from __future__ import annotations

import contextlib
import json
import string
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.create2.oi import STREAM_HEADER, StreamParser
from logs.errors import NotMcapError
from logs.mcap_walk import MAGIC
from logs.reader import scan_log
from messages.codec import Decoder, MessageError, decode, encode
from messages.control import Schedule, WheelCommand
from messages.registry import MESSAGE_TYPES
from messages.runtime import EStop
from messages.tracker import BodyPose, TrackerFrame
from tandem.config.contact_input import read_contact_input
from tandem.config.scenario_file import ScenarioError, load_scenario
from tandem.config.shipped import SHIPPED_DIR
from tandem.errors import UsageError
from tests.conftest import REPO

FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
L_SHAPE = SHIPPED_DIR / "l_shape.toml"

# JSON-like values, nested a few levels deep, with the odd huge or non-finite number.
scalars = (
    st.none()
    | st.booleans()
    | st.integers()
    | st.integers(min_value=10**300, max_value=10**400)  # beyond any float
    | st.floats()
    | st.text(max_size=20)
)
json_values = st.recursive(
    scalars,
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=10), inner, max_size=5),
    max_leaves=25,
)


@FAST
@given(st.binary(max_size=400))
def test_the_codec_refuses_any_bytes_with_a_message_error(data: bytes) -> None:
    for cls in (TrackerFrame, Schedule, EStop, WheelCommand):
        with contextlib.suppress(MessageError):
            decode(cls, data)


@FAST
@given(json_values, st.sampled_from(sorted(MESSAGE_TYPES)))
def test_the_codec_refuses_any_json_object_with_a_message_error(value: Any, type_name: str) -> None:
    cls = MESSAGE_TYPES[type_name]
    obj = value if not isinstance(value, dict) else {"type": type_name, "version": cls.VERSION, **value}
    try:
        text = json.dumps(obj)
    except ValueError:
        return  # not representable as JSON
    decoder = Decoder(cls)
    assert decoder(text) is None or decoder.accepted == 1  # a decoder never raises


@FAST
@given(st.lists(st.tuples(st.sampled_from(["part", "r1", "r2"]), st.floats(-1e3, 1e3), st.floats(-1e3, 1e3))))
def test_a_valid_frame_survives_the_round_trip(bodies: list[tuple[str, float, float]]) -> None:
    frame = TrackerFrame(1, 2, tuple(BodyPose(n, x, y, 0.5) for n, x, y in bodies))
    assert decode(TrackerFrame, encode(frame)) == frame


def _frame(left: int, right: int) -> bytes:
    """A valid stream frame of packets 43 and 44 (what a Create 2 streams)."""
    body = bytes([STREAM_HEADER, 6, 43]) + left.to_bytes(2, "big") + bytes([44]) + right.to_bytes(2, "big")
    return body + bytes([(-sum(body)) & 0xFF])


pieces = st.lists(
    st.one_of(
        st.binary(max_size=30),
        st.tuples(st.integers(0, 65535), st.integers(0, 65535)).map(lambda lr: _frame(*lr)),
    ),
    max_size=25,
)


@FAST
@given(pieces, st.integers(1, 13))
def test_the_stream_parser_never_raises_and_finds_every_real_frame(parts: list[bytes], chunk: int) -> None:
    """Garbage between frames, any chunking: the parser never raises and loses no real frame."""
    stream = b"".join(parts)
    real = sum(1 for p in parts if len(p) == 10 and p[0] == STREAM_HEADER and p[1] == 6 and sum(p) & 0xFF == 0)
    parser = StreamParser()
    found = []
    for k in range(0, len(stream), chunk):
        found += parser.feed(stream[k : k + chunk])
    assert parser.frames == len(found)
    assert len(found) >= real  # garbage may happen to form a valid frame, never hide a real one


toml_keys = st.text(alphabet=string.ascii_lowercase + "_.", min_size=1, max_size=25)
toml_values = st.one_of(
    st.integers(),
    st.integers(min_value=10**300, max_value=10**400),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.text(max_size=15).map(json.dumps),
    st.lists(st.integers(-5, 5), max_size=4).map(str),
    st.sampled_from(["true", "[[[[[[", "1e308", "-1e308", "nan", '"\\u0000"']),
)


@FAST
@given(st.lists(st.tuples(toml_keys, toml_values), max_size=4))
def test_the_scenario_loader_refuses_any_override_with_a_scenario_error(pairs: list[tuple[str, Any]]) -> None:
    overrides = [f"{k}={v}" for k, v in pairs]
    with contextlib.suppress(ScenarioError):
        load_scenario(L_SHAPE, overrides)


@FAST
@given(st.binary(max_size=300))
def test_the_scenario_loader_refuses_any_file_with_a_scenario_error(data: bytes) -> None:
    path = _tmp() / "s.toml"
    path.write_bytes(data)
    with contextlib.suppress(ScenarioError):
        load_scenario(path)


GOOD_CONTACT = json.loads((REPO / "tests" / "data" / "theta_plus_three_solutions.json").read_text())


@FAST
@given(st.sampled_from(sorted(GOOD_CONTACT)), json_values)
def test_the_contact_input_refuses_any_field_value_with_a_usage_error(key: str, value: Any) -> None:
    cfg = {**GOOD_CONTACT, key: value}
    path = _tmp() / "c.json"
    try:
        path.write_text(json.dumps(cfg))
    except ValueError:
        return
    with contextlib.suppress(UsageError):
        read_contact_input(path)


@FAST
@given(st.binary(max_size=300), st.booleans())
def test_the_log_reader_refuses_or_reads_any_bytes(data: bytes, with_magic: bool) -> None:
    path = _tmp() / "l.mcap"
    path.write_bytes((MAGIC if with_magic else b"") + data)
    try:
        scan = scan_log(path)
    except NotMcapError:
        assert not with_magic or len(MAGIC + data) < len(MAGIC)
        return
    assert scan.messages >= 0


_TMP: list[Path] = []


def _tmp() -> Path:
    """One scratch directory for the whole module (hypothesis reruns a test body many times)."""
    if not _TMP:
        import tempfile

        _TMP.append(Path(tempfile.mkdtemp(prefix="tandem-props-")))
    return _TMP[0]


def _small_log() -> bytes:
    from mcap.writer import CompressionType, Writer

    path = _tmp() / "small.mcap"
    if not path.exists():
        with path.open("wb") as f:
            w = Writer(f, chunk_size=600, compression=CompressionType.ZSTD)
            w.start(profile="", library="test")
            channel = w.register_channel("tandem/t/x", "json", w.register_schema("tandem.X", "jsonschema", b"{}"))
            for i in range(120):
                w.add_message(channel, i, json.dumps({"i": i}).encode(), i, i)
            w.finish()  # type: ignore[no-untyped-call]
    return path.read_bytes()


@FAST
@given(st.lists(st.tuples(st.floats(0.0, 1.0), st.binary(min_size=1, max_size=16)), min_size=1, max_size=4))
def test_a_damaged_log_never_stops_the_reader(damage: list[tuple[float, bytes]]) -> None:
    """Overwrite a few spans of a valid log anywhere (magic included): the reader reads what is left or
    refuses a file that no longer starts like MCAP; it never raises anything else nor invents messages."""
    raw = bytearray(_small_log())
    for where, data in damage:
        at = int(where * (len(raw) - 1))
        raw[at : at + len(data)] = data
    path = _tmp() / "damaged.mcap"
    path.write_bytes(bytes(raw))
    try:
        scan = scan_log(path)
    except NotMcapError:
        assert bytes(raw[: len(MAGIC)]) != MAGIC
        return
    assert 0 <= scan.messages <= 120
