"""An `mcap.writer.Writer` whose `add_message` is one struct pack and two record writes: the same file, faster.

The stock `add_message` builds a `Message` dataclass and writes it field by field (a seek back to patch the record
length, six small writes, a dozen Python calls per message); that cost most of the recorder's time. `FastWriter`
writes the same record in one go and keeps the same books the stock writer keeps — the file statistics, the chunk's
time range and message index, the chunk closed as soon as it passes `chunk_size` — in the stock writer's own objects,
so everything else (schemas, channels, chunks, summary, CRCs) is the stock code and the file is byte for byte the
stock writer's. Stock and fast calls may be mixed on one writer.

That leans on mcap's private state: the writer's `__statistics` and `__chunk_builder` (and that builder's fields,
public ones of a private class). So the fast path is used only on the mcap versions it was verified on
(`TESTED_MCAP`, the range `pyproject.toml` pins), when every one of those attributes is there with the expected
type, and when a once-per-process self-test writes the same bytes both ways; otherwise the writer logs why and
keeps the stock `add_message` (slower, never a different file, never an error of its own).
"""

from __future__ import annotations

import functools
import io
import logging
import struct
from collections import defaultdict
from collections.abc import Callable
from importlib.metadata import PackageNotFoundError, version
from typing import IO, Any

from mcap.opcode import Opcode
from mcap.records import MessageIndex, Statistics
from mcap.writer import CompressionType, Writer

_log = logging.getLogger(__name__)

# [lowest, first untested) mcap (major, minor) the fast path was verified on: 1.5 and 1.6 have the same writer,
# chunk builder, records and record builder; 1.4 has no `Writer.flush`. Keep in step with pyproject.toml's pin.
TESTED_MCAP = ((1, 5), (1, 7))

# opcode, record length, channel id, sequence, log time, publish time: `Message.write`'s fields in one pack.
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_MESSAGE_FIELDS = 2 + 4 + 8 + 8  # what the record length counts besides the data

AddMessage = Callable[..., None]  # (channel_id, log_time, data, publish_time, sequence=0), as Writer.add_message


def _mcap_version() -> str:
    try:
        return version("mcap")
    except PackageNotFoundError:
        return "unknown"


def _version_reason(v: str) -> str | None:
    """Why mcap `v` is outside the verified range, or None."""
    try:
        major, minor = (int(p) for p in v.split(".")[:2])
    except ValueError:
        return f"mcap version {v!r} is unreadable"
    low, high = TESTED_MCAP
    if not low <= (major, minor) < high:
        return f"mcap {v} is outside the verified {low[0]}.{low[1]} to <{high[0]}.{high[1]}"
    return None


def _unsupported(writer: Writer) -> str | None:
    """Why `writer` lacks the state the fast path keeps its books in, or None."""
    # Looked up with defaults and type-checked here, once: a renamed or retyped private attribute in another mcap
    # means the stock path, not an AttributeError in the middle of a recording.
    stats = getattr(writer, "_Writer__statistics", None)
    counts = getattr(stats, "channel_message_counts", None)
    builder = getattr(writer, "_Writer__chunk_builder", None)
    records = getattr(builder, "record_writer", None)
    checks = [
        (callable(getattr(Writer, "flush", None)), "mcap.writer.Writer has no flush()"),
        (isinstance(stats, Statistics), "the writer has no _Writer__statistics"),
        *(
            (isinstance(getattr(stats, name, None), int), f"the writer's statistics have no int {name}")
            for name in ("message_count", "message_start_time", "message_end_time")
        ),
        (
            isinstance(counts, defaultdict) and counts.default_factory is int,
            "the writer's statistics have no defaultdict(int) channel_message_counts",
        ),
        (builder is not None, "the writer has no chunk builder (unchunked, or _Writer__chunk_builder is gone)"),
        *(
            (isinstance(getattr(builder, name, None), int), f"the chunk builder has no int {name}")
            for name in ("num_messages", "message_start_time", "message_end_time")
        ),
        (isinstance(getattr(builder, "message_indices", None), dict), "the chunk builder has no message_indices dict"),
        (
            callable(getattr(records, "write", None)) and isinstance(getattr(records, "count", None), int),
            "the chunk builder has no record_writer with write() and count",
        ),
    ]
    return next((reason for ok, reason in checks if not ok), None)


def _lean_add_message(writer: Writer, chunk_size: int) -> AddMessage | str:
    """The fast `add_message` of `writer` (built with `chunk_size`), or why it cannot have one."""
    reason = _unsupported(writer)
    if reason is not None:
        return reason
    # Private and not in the stubs: getattr rather than an attribute access mypy would reject.
    stats: Statistics = getattr(writer, "_Writer__statistics")  # noqa: B009
    counts = stats.channel_message_counts
    builder: Any = getattr(writer, "_Writer__chunk_builder")  # noqa: B009
    records: Any = builder.record_writer

    pack = _MESSAGE_HEAD.pack
    head_size = _MESSAGE_HEAD.size
    opcode = int(Opcode.MESSAGE)
    stock_add = writer.add_message  # bound now: the class's method, before the instance shadows it
    close_chunk = Writer.flush  # the stock finalize, reached through public API (it also flushes the stream)

    def add_message(channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        # Anything but bytes (bytearray, memoryview …) goes the stock way: its len() need not be its byte count,
        # and what the stock writer accepts or rejects stays its call.
        if data.__class__ is not bytes:
            stock_add(channel_id, log_time, data, publish_time, sequence)
            return
        n = len(data)
        # Packed before any state changes: a bad field raises with the writer untouched (the stock writer leaves a
        # half-written record in the chunk).
        head = pack(opcode, _MESSAGE_FIELDS + n, channel_id, sequence, log_time, publish_time)
        # Through the record builder's public write() and count rather than its private buffer: a tenth slower
        # writes (one Python call more each), one private attribute fewer.
        offset = records.count
        records.write(head)
        records.write(data)
        # ChunkBuilder.add_message's books: the chunk's time range and the message's (log time, offset) in its
        # channel's index, created on the channel's first message of the chunk (the index order is that order).
        # (Compares, not min()/max(): a builtin call costs as much as the rest of these books.)
        if not builder.num_messages or log_time < builder.message_start_time:
            builder.message_start_time = log_time
        if log_time > builder.message_end_time:  # noqa: PLR1730
            builder.message_end_time = log_time
        index = builder.message_indices.get(channel_id)
        if index is None:
            index = builder.message_indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        index.records.append((log_time, offset))
        builder.num_messages += 1
        # Writer.add_message's books: the file statistics.
        if not stats.message_count or log_time < stats.message_start_time:
            stats.message_start_time = log_time
        if log_time > stats.message_end_time:  # noqa: PLR1730
            stats.message_end_time = log_time
        counts[channel_id] += 1
        stats.message_count += 1
        # Writer.__maybe_finalize_chunk: closed once the chunk's records pass chunk_size.
        if offset + head_size + n > chunk_size:
            close_chunk(writer)  # type: ignore[no-untyped-call]

    return add_message


def _probe_bytes(fast: bool) -> bytes:
    """A small file exercising what the fast path touches, written with the stock or the fast add_message."""
    out = io.BytesIO()
    chunk_size = 300  # several chunks, one message larger than a chunk
    w = Writer(out, chunk_size=chunk_size, compression=CompressionType.NONE)
    w.start(profile="", library="probe")
    add: AddMessage = w.add_message
    if fast:
        lean = _lean_add_message(w, chunk_size)
        if isinstance(lean, str):
            raise RuntimeError(lean)
        add = lean
    s1 = w.register_schema("a", "jsonschema", b"{}")
    c1 = w.register_channel("/a", "json", s1)
    c2 = w.register_channel("/b", "json", 0)
    for k in range(40):
        add(c1 if k % 3 else c2, 1_000 + (k // 2) * 7 - (k % 5), b"x" * (k % 9), 2_000 + k, k)
        if k == 20:
            c3 = w.register_channel("/c", "protobuf", w.register_schema("b", "protobuf", b"\x01"))
            add(c3, 900, b"", 900)
            w.flush()  # type: ignore[no-untyped-call]
    add(c2, 5_000, b"y" * 1_000, 5_000)
    add(c1, 5_000, b"", 5_000, 7)
    w.finish()  # type: ignore[no-untyped-call]
    return out.getvalue()


@functools.cache
def _self_test(mcap_version: str) -> str | None:
    """Why the fast path does not write what the stock one does on this mcap, or None (once per process)."""
    try:
        if _probe_bytes(fast=True) != _probe_bytes(fast=False):
            return f"the fast add_message writes other bytes than mcap {mcap_version}'s"
    except Exception as e:  # whatever breaks in the probe means the stock path, not a failed recording
        return f"the fast add_message self-test failed: {e!r}"
    return None


class FastWriter(Writer):
    """`mcap.writer.Writer` with the fast `add_message` where it is verified to write the same file.

    Same constructor and methods as the stock writer; `fast` tells which `add_message` it uses and
    `fallback_reason` why not the fast one.
    """

    def __init__(
        self,
        output: str | IO[Any] | io.BufferedWriter,
        chunk_size: int = 1024 * 1024,
        compression: CompressionType = CompressionType.ZSTD,
        **options: Any,
    ) -> None:
        """As `Writer(output, chunk_size, compression, **options)`; logs a warning if it keeps the stock path."""
        super().__init__(output, chunk_size=chunk_size, compression=compression, **options)
        self.fallback_reason: str | None = None
        self.fast = False
        try:
            self._use_fast_path(chunk_size)
        except Exception as e:  # never let the optimisation stop a recording from starting
            self.fallback_reason = f"checking the fast path failed: {e!r}"
        if not self.fast:
            _log.warning("MCAP writer uses mcap's stock add_message (slower, same file): %s", self.fallback_reason)

    def _use_fast_path(self, chunk_size: int) -> None:
        v = _mcap_version()
        reason = _version_reason(v)
        lean: AddMessage | str = reason if reason is not None else _lean_add_message(self, chunk_size)
        if not isinstance(lean, str):
            reason = _self_test(v)
            if reason is None:
                # An instance attribute shadows the method: callers that bind `writer.add_message` get the fast
                # function itself, one call per message instead of two.
                self.add_message = lean  # type: ignore[method-assign]
                self.fast = True
                return
            lean = reason
        self.fallback_reason = lean
