"""The fast MCAP writer on real files: byte for byte the stock writer's, and the stock path whenever it is unsure."""

from __future__ import annotations

import logging
import random
import struct
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from logs import mcap_fast_writer
from logs.mcap_fast_writer import FastWriter

# (channel index, log time, payload, publish time, sequence); channel index into the channels `_write` registers.
Msg = tuple[int, int, bytes, int, int]
Add = Callable[..., None]


@pytest.fixture(autouse=True)
def _fresh_self_test() -> Iterator[None]:
    # The self-test verdict is cached per process: a test that breaks the fast path must not leak its verdict.
    mcap_fast_writer._self_test.cache_clear()
    yield
    mcap_fast_writer._self_test.cache_clear()


def _messages(n: int, seed: int, big: int) -> list[Msg]:
    """Several channels, empty and `big`-byte payloads among small ones, log times with ties and going back."""
    rng = random.Random(seed)
    out: list[Msg] = []
    t = 1_700_000_000_000_000_000
    for _ in range(n):
        t += rng.choice((0, 0, 1, 1_000_000, -5))  # ties, and now and then an earlier log time than the last
        size = rng.choice((0, 1, 17, 200, 3_000, big))
        out.append((rng.randrange(4), t, rng.randbytes(size), t + rng.randrange(10**6), rng.randrange(2**32)))
    return out


def _write(
    writer: Writer, messages: list[Msg], mixed: bool = False, first: Callable[[Writer], None] | None = None
) -> None:
    """The same session on `writer`: metadata, schemas, channels (one registered mid-run), flushes, attachment.

    `mixed`: every seventh message through the stock method. `first`: run on the writer before the schemas.
    """
    writer.start(profile="", library="test")
    writer.add_metadata("manifest", {"run": "1"})
    if first is not None:
        first(writer)
    sj = writer.register_schema("tandem.A", "jsonschema", b'{"type":"object"}')
    sp = writer.register_schema("foxglove.Pose", "protobuf", b"\x0a\x03abc")
    channels = [
        writer.register_channel("tandem/t/a", "json", sj),
        writer.register_channel("/viz/p", "protobuf", sp),
        writer.register_channel("raw", "json", 0),
    ]
    stock = Writer.add_message.__get__(writer)  # the class's method, whatever the instance shadows it with
    for k, (ci, t, data, pub, seq) in enumerate(messages):
        if k == len(messages) // 3:
            channels.append(writer.register_channel("late", "json", sj, {"m": "1"}))
            writer.flush()  # type: ignore[no-untyped-call]
        if k == len(messages) // 2:
            writer.add_attachment(t, t, "a.bin", "application/octet-stream", b"att")
        cid = channels[ci % len(channels)]
        add: Add = stock if mixed and k % 7 == 3 else writer.add_message
        if k % 11 == 5:
            add(channel_id=cid, log_time=t, data=data, publish_time=pub, sequence=seq)
        else:
            add(cid, t, data, pub, seq)
    writer.finish()  # type: ignore[no-untyped-call]


def _both(tmp_path: Path, messages: list[Msg], mixed: bool = False, **options: Any) -> tuple[bytes, bytes]:
    """The bytes of the stock writer's file and the fast writer's, and asserts the fast writer took the fast path."""
    stock_path, fast_path = tmp_path / "stock.mcap", tmp_path / "fast.mcap"
    with stock_path.open("wb") as f:
        _write(Writer(f, **options), messages)
    with fast_path.open("wb") as f:
        fast = FastWriter(f, **options)
        assert fast.fast, fast.fallback_reason
        _write(fast, messages, mixed)
    return stock_path.read_bytes(), fast_path.read_bytes()


def _read_back(data: bytes, path: Path) -> list[tuple[str, int, int, int, bytes]]:
    """Every message of a file with its CRCs checked, in file order, and asserts the summary agrees."""
    path.write_bytes(data)
    with path.open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        got = [
            (c.topic, m.log_time, m.publish_time, m.sequence, m.data)
            for _, c, m in reader.iter_messages(log_time_order=False)
        ]
        summary = reader.get_summary()
    assert summary is not None
    assert summary.statistics is not None
    assert summary.statistics.message_count == len(got)
    return got


@pytest.mark.parametrize(
    ("compression", "chunk_size", "big"),
    [
        (CompressionType.NONE, 4_096, 10_000),  # many chunks, payloads several chunks long
        (CompressionType.ZSTD, 4_096, 10_000),
        (CompressionType.LZ4, 4_096, 10_000),
        (CompressionType.ZSTD, 4 * 1024 * 1024, 1_500_000),  # the recorder's chunks, crossed by MB payloads
    ],
)
def test_fast_writer_writes_the_stock_writers_bytes(
    tmp_path: Path, compression: CompressionType, chunk_size: int, big: int
) -> None:
    messages = _messages(600, seed=chunk_size + big, big=big)
    stock, fast = _both(tmp_path, messages, compression=compression, chunk_size=chunk_size)
    assert fast == stock
    got = _read_back(fast, tmp_path / "check.mcap")
    assert [(t, d) for _, t, _, _, d in got] == [(t, d) for _, t, d, _, _ in messages]


def test_chunks_index_and_statistics_match_on_a_file_of_many_chunks(tmp_path: Path) -> None:
    messages = _messages(400, seed=3, big=5_000)
    stock, fast = _both(tmp_path, messages, compression=CompressionType.NONE, chunk_size=1_000)
    assert fast == stock
    (tmp_path / "f.mcap").write_bytes(fast)
    with (tmp_path / "f.mcap").open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert summary.statistics is not None
    assert summary.statistics.chunk_count > 100  # the comparison spans many chunk boundaries
    assert summary.statistics.message_start_time == min(t for _, t, _, _, _ in messages)


def test_stock_and_fast_calls_mix_on_one_writer(tmp_path: Path) -> None:
    # Both keep their books in the same objects, so a writer may take either call for any message.
    stock, fast = _both(tmp_path, _messages(300, seed=4, big=9_000), mixed=True, chunk_size=2_048)
    assert fast == stock


def test_non_bytes_payloads_and_options_give_the_stock_bytes(tmp_path: Path) -> None:
    messages = _messages(120, seed=5, big=3_000)
    options: dict[str, Any] = {"chunk_size": 1_024, "enable_data_crcs": True, "repeat_channels": False}
    stock_path, fast_path = tmp_path / "stock.mcap", tmp_path / "fast.mcap"
    for path, cls in ((stock_path, Writer), (fast_path, FastWriter)):
        with path.open("wb") as f:
            w = cls(f, **options)
            w.start()
            cid = w.register_channel("c", "json", 0)
            for k, (_, t, data, pub, seq) in enumerate(messages):
                payload: Any = (bytearray(data), memoryview(data), data)[k % 3]
                w.add_message(cid, t, payload, pub, seq)
            w.finish()  # type: ignore[no-untyped-call]
    assert fast_path.read_bytes() == stock_path.read_bytes()


def test_a_bad_field_raises_and_leaves_the_file_as_without_that_message(tmp_path: Path) -> None:
    messages = _messages(50, seed=6, big=500)
    stock_path, fast_path = tmp_path / "stock.mcap", tmp_path / "fast.mcap"
    with stock_path.open("wb") as f:
        _write(Writer(f, chunk_size=512), messages)

    def bad_fields(w: Writer) -> None:
        with pytest.raises(struct.error):
            w.add_message(70_000, 1, b"x", 1)  # channel id past 16 bits
        with pytest.raises(struct.error):
            w.add_message(1, -1, b"x", 1)  # negative log time

    with fast_path.open("wb") as f:
        _write(FastWriter(f, chunk_size=512), messages, first=bad_fields)
    assert fast_path.read_bytes() == stock_path.read_bytes()


# -- the stock path when the fast one is not verified ------------------------------------------------------------


def _fallback_file(tmp_path: Path, make: Callable[[Any], Writer], caplog: pytest.LogCaptureFixture) -> str:
    """Writes with `make(file)` and the stock writer; asserts the same valid file and returns the logged reason."""
    messages = _messages(200, seed=7, big=4_000)
    stock_path, fast_path = tmp_path / "stock.mcap", tmp_path / "fast.mcap"
    with stock_path.open("wb") as f:
        _write(Writer(f, chunk_size=2_048), messages)
    with caplog.at_level(logging.WARNING, logger=mcap_fast_writer.__name__), fast_path.open("wb") as f:
        w = make(f)
        assert isinstance(w, FastWriter)
        assert not w.fast
        assert "add_message" not in vars(w)  # the class's stock method, not shadowed
        _write(w, messages)
    assert fast_path.read_bytes() == stock_path.read_bytes()
    assert len(_read_back(fast_path.read_bytes(), tmp_path / "check.mcap")) == len(messages)
    assert w.fallback_reason is not None
    assert any(w.fallback_reason in r.getMessage() and "stock add_message" in r.getMessage() for r in caplog.records)
    return w.fallback_reason


# Each attribute the fast path reads, as a path from the writer.
_ATTRIBUTES = [
    ("_Writer__statistics",),
    ("_Writer__statistics", "message_count"),
    ("_Writer__statistics", "message_start_time"),
    ("_Writer__statistics", "channel_message_counts"),
    ("_Writer__chunk_builder",),
    ("_Writer__chunk_builder", "num_messages"),
    ("_Writer__chunk_builder", "message_end_time"),
    ("_Writer__chunk_builder", "message_indices"),
    ("_Writer__chunk_builder", "record_writer"),
]


@pytest.mark.parametrize("attribute", _ATTRIBUTES, ids=".".join)
def test_a_missing_attribute_means_the_stock_path(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, attribute: tuple[str, ...]
) -> None:
    class Hidden(FastWriter):
        """Deletes the attribute from this instance while the fast path is looked for, as an mcap without it
        would have it; puts it back after, since this mcap's own stock code still needs it to write."""

        def _use_fast_path(self, chunk_size: int) -> None:
            owner: Any = self
            for name in attribute[:-1]:
                owner = getattr(owner, name)
            value = getattr(owner, attribute[-1])
            delattr(owner, attribute[-1])
            try:
                super()._use_fast_path(chunk_size)
            finally:
                setattr(owner, attribute[-1], value)

    reason = _fallback_file(tmp_path, lambda f: Hidden(f, chunk_size=2_048), caplog)
    assert attribute[-1].removeprefix("_Writer_") in reason


def test_a_writer_without_flush_means_the_stock_path(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    # mcap 1.4's writer has no flush(), which the fast path closes chunks with: deleted from the class while the
    # writer is made.
    def make(f: Any) -> Writer:
        monkeypatch.delattr(Writer, "flush")
        w = FastWriter(f, chunk_size=2_048)
        monkeypatch.undo()  # `_write` flushes: the stock writer writing the file needs it back
        return w

    assert "flush" in _fallback_file(tmp_path, make, caplog)


@pytest.mark.parametrize("version", ["1.4.0", "1.7.0", "2.0.1", "unknown"])
def test_an_untested_mcap_version_means_the_stock_path(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch, version: str
) -> None:
    monkeypatch.setattr(mcap_fast_writer, "_mcap_version", lambda: version)
    assert version in _fallback_file(tmp_path, lambda f: FastWriter(f, chunk_size=2_048), caplog)


def test_the_tested_range_is_the_pinned_one() -> None:
    pyproject = (Path(__file__).resolve().parents[2] / "pyproject.toml").read_text()
    (low_major, low_minor), (high_major, high_minor) = mcap_fast_writer.TESTED_MCAP
    assert f'"mcap>={low_major}.{low_minor},<{high_major}.{high_minor}"' in pyproject
    assert mcap_fast_writer._version_reason(mcap_fast_writer._mcap_version()) is None


def test_a_self_test_mismatch_means_the_stock_path(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A record layout the installed mcap does not write (big-endian here): caught before any file is written.
    monkeypatch.setattr(mcap_fast_writer, "_MESSAGE_HEAD", struct.Struct(">BQHIQQ"))
    assert "other bytes" in _fallback_file(tmp_path, lambda f: FastWriter(f, chunk_size=2_048), caplog)


def test_an_unchunked_writer_keeps_the_stock_path(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    messages = _messages(60, seed=8, big=100)
    stock_path, fast_path = tmp_path / "stock.mcap", tmp_path / "fast.mcap"
    with stock_path.open("wb") as f:
        _write(Writer(f, use_chunking=False), messages)
    with caplog.at_level(logging.WARNING, logger=mcap_fast_writer.__name__), fast_path.open("wb") as f:
        w = FastWriter(f, use_chunking=False)
        assert not w.fast
        _write(w, messages)
    assert fast_path.read_bytes() == stock_path.read_bytes()
    assert w.fallback_reason is not None
    assert "chunk builder" in w.fallback_reason
