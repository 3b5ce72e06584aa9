"""Every readable record of an MCAP file, damaged or cut short: a damaged chunk is skipped, not the rest.

The mcap library's stream reader stops at the first record it cannot read: one flipped byte in a chunk (a zstd
error, a CRC mismatch) or a zeroed length lost everything after it. This walker reads the top-level records
itself. A chunk that does not decompress, fails its CRC or holds a malformed record is counted as damaged, with
its offset, and skipped; after a record whose header is garbage (a zeroed region, a length past the end) the
walk resumes at the next chunk, found through the summary's chunk index when the file has one (as upstream
`mcap recover` uses it) or else by looking for the next record that reads as a valid chunk. What follows a cut
(a killed writer's last, unfinished record) ends the walk, as before.

With a summary, its schemas and channels come first, so messages whose channel was declared in a damaged chunk
still have one.
"""

from __future__ import annotations

import mmap
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import breakup_chunk

from logs.errors import NotMcapError

MAGIC = b"\x89MCAP0\r\n"
_HEAD = 9  # opcode (1) + length (8)
_FOOTER_LEN = _HEAD + 20  # summary start (8), summary offset start (8), summary CRC (4)
_READERS: dict[int, Any] = {
    Opcode.HEADER: Header,
    Opcode.FOOTER: Footer,
    Opcode.SCHEMA: Schema,
    Opcode.CHANNEL: Channel,
    Opcode.MESSAGE: Message,
    Opcode.CHUNK: Chunk,
    Opcode.MESSAGE_INDEX: MessageIndex,
    Opcode.CHUNK_INDEX: ChunkIndex,
    Opcode.ATTACHMENT: Attachment,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex,
    Opcode.STATISTICS: Statistics,
    Opcode.METADATA: Metadata,
    Opcode.METADATA_INDEX: MetadataIndex,
    Opcode.SUMMARY_OFFSET: SummaryOffset,
    Opcode.DATA_END: DataEnd,
}
_COMPRESSIONS = (b"", b"zstd", b"lz4")


@dataclass
class WalkReport:
    """What the walk skipped.

    Attributes:
        damaged: (offset, reason) of each damaged chunk or unreadable region skipped.
        stopped_at: why the walk ended before the footer ("" when it reached it).
        indexed: the summary's chunk index was used.
    """

    damaged: list[tuple[int, str]] = field(default_factory=list)
    stopped_at: str = ""
    indexed: bool = False


def _read(opcode: int, body: bytes) -> Any:
    stream = ReadDataStream(BytesIO(body))
    cls = _READERS[opcode]
    return cls.read(stream, len(body)) if opcode == Opcode.MESSAGE else cls.read(stream)


def _plausible_chunk(data: Any, pos: int, end: int) -> bool:
    """A cheap test of a chunk header at `pos`: opcode, a length inside the file, a known compression."""
    if pos + _HEAD + 36 > end or data[pos] != Opcode.CHUNK:
        return False
    (length,) = struct.unpack_from("<Q", data, pos + 1)
    if pos + _HEAD + length > end or length < 36:
        return False
    (clen,) = struct.unpack_from("<I", data, pos + _HEAD + 28)
    if clen > 4:
        return False
    return bytes(data[pos + _HEAD + 32 : pos + _HEAD + 32 + clen]) in _COMPRESSIONS


def _summary(data: Any, end: int) -> tuple[list[Any], list[int]]:
    """Schemas and channels of the summary section, and the chunk start offsets of its index ([] without one)."""
    if end < len(MAGIC) + _FOOTER_LEN or bytes(data[end - len(MAGIC) : end]) != MAGIC:
        return [], []
    foot = end - len(MAGIC) - _FOOTER_LEN
    if data[foot] != Opcode.FOOTER:
        return [], []
    summary_start, _, _ = struct.unpack_from("<QQI", data, foot + _HEAD)
    if not len(MAGIC) <= summary_start < foot:
        return [], []
    records: list[Any] = []
    starts: list[int] = []
    pos = summary_start
    try:
        while pos + _HEAD <= foot:
            opcode = data[pos]
            (length,) = struct.unpack_from("<Q", data, pos + 1)
            if pos + _HEAD + length > foot:
                break
            if opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                records.append(_read(opcode, bytes(data[pos + _HEAD : pos + _HEAD + length])))
            elif opcode == Opcode.CHUNK_INDEX:
                index = _read(opcode, bytes(data[pos + _HEAD : pos + _HEAD + length]))
                starts.append(int(index.chunk_start_offset))
            pos += _HEAD + length
    except Exception:  # a damaged summary is no worse than none: the walk then finds chunks by looking
        return [], []
    return records, sorted(set(starts))


def _resume(data: Any, after: int, end: int, starts: list[int]) -> int | None:
    """Where to go on after an unreadable region at `after`: the next indexed chunk, else the next plausible one."""
    for s in starts:
        if s > after and _plausible_chunk(data, s, end):
            return s
    pos = after + 1
    while True:
        pos = int(data.find(bytes([Opcode.CHUNK]), pos, end))
        if pos < 0:
            return None
        if _plausible_chunk(data, pos, end):
            try:
                breakup_chunk(_read(Opcode.CHUNK, bytes(data[pos + _HEAD : pos + _HEAD + _length(data, pos)])), True)
            except Exception:
                pos += 1
                continue
            return pos
        pos += 1


def _length(data: Any, pos: int) -> int:
    (length,) = struct.unpack_from("<Q", data, pos + 1)
    return int(length)


def walk(path: Path, report: WalkReport) -> Iterator[Any]:
    """Every readable record of `path` in file order (a chunk's records in place of the chunk).

    Raises:
        NotMcapError: the file does not start with the MCAP magic.
        OSError: the file cannot be read.
    """
    with path.open("rb") as f:
        size = f.seek(0, 2)
        if size < len(MAGIC):
            msg = f"{path}: not an MCAP file ({'empty' if size == 0 else f'{size} bytes'}, no MCAP magic)"
            raise NotMcapError(msg)
        f.seek(0)
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
            if bytes(data[: len(MAGIC)]) != MAGIC:
                msg = f"{path}: not an MCAP file (it does not start with the MCAP magic)"
                raise NotMcapError(msg)
            yield from _walk(data, size, report)


def _walk(data: Any, end: int, report: WalkReport) -> Iterator[Any]:
    declared, starts = _summary(data, end)
    report.indexed = bool(starts)
    yield from declared
    pos = len(MAGIC)
    while pos < end:
        if end - pos == len(MAGIC) and bytes(data[pos:end]) == MAGIC:
            return  # the closing magic
        problem = ""
        length = 0
        if pos + _HEAD > end:
            problem = f"record header at offset {pos} cut short (file ends)"
        else:
            opcode, length = data[pos], _length(data, pos)
            if opcode not in _READERS:
                problem = f"unknown record opcode 0x{opcode:02x} at offset {pos}"
            elif pos + _HEAD + length > end:
                problem = f"record at offset {pos} runs past the end of the file ({length} bytes)"
        if not problem:
            body = bytes(data[pos + _HEAD : pos + _HEAD + length])
            try:
                record = _read(opcode, body)
                inner = breakup_chunk(record, validate_crc=True) if opcode == Opcode.CHUNK else [record]
            except Exception as err:  # zstd, CRC, struct and decode errors of a damaged record
                problem = (
                    f"{'chunk' if opcode == Opcode.CHUNK else 'record'} at offset {pos}: {type(err).__name__}: {err}"
                )
            else:
                yield from inner
                if opcode == Opcode.FOOTER:
                    return
                pos += _HEAD + length
                continue
        nxt = _resume(data, pos, end, starts)
        if nxt is None:
            report.stopped_at = problem
            return
        report.damaged.append((pos, problem))
        pos = nxt
