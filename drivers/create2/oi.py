"""Pure codec for the subset of the iRobot Create 2 Open Interface (OI) that Tandem uses. No I/O here.

Every number below comes from the "iRobot Create 2 Open Interface (OI) Specification based on the iRobot
Roomba 600" (the public OI spec; section names cited next to each table). The pty emulator in
`sim_backend/create2_emulator.py` re-implements the same subset from the spec on purpose and does not import
this module, so that the two can disagree when one of them is wrong.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from enum import IntEnum, unique
from types import MappingProxyType

logger = logging.getLogger(__name__)

BAUD_RATE = 115200
"""Default OI baud rate, 8N1 (spec: "Serial Port Settings")."""


@unique
class Opcode(IntEnum):
    """OI command opcodes (spec: "Open Interface Command Reference")."""

    START = 128  # Getting Started: starts the OI, any mode → Passive
    RESET = 7  # Getting Started: reboots the robot, → Off
    STOP = 173  # Getting Started: stops the OI and every stream, → Off
    SAFE = 131  # Mode: → Safe (falls back to Passive on cliff, wheel drop or charger)
    FULL = 132  # Mode: → Full (no safety reflexes)
    DRIVE_DIRECT = 145  # Actuator: [right hi][right lo][left hi][left lo], Safe or Full only
    STREAM = 148  # Input: [n][id 1]…[id n], frames every 15 ms
    PAUSE_RESUME_STREAM = 150  # Input: [0] pauses, [1] resumes; the packet list is kept


@unique
class PacketId(IntEnum):
    """Sensor packet ids used by Tandem (spec: "Roomba Open Interface Sensor Packets")."""

    CHARGING_STATE = 21
    BATTERY_CHARGE = 25
    BATTERY_CAPACITY = 26
    LEFT_ENCODER_COUNTS = 43
    RIGHT_ENCODER_COUNTS = 44


PACKET_SIZES: Mapping[PacketId, int] = MappingProxyType(
    {
        # Packets 43/44: cumulative raw encoder counts, 2 bytes, high byte first, rolling over at 16 bits. The
        # spec text calls them signed (rolling from 32767 to -32768); only differences matter and the bit
        # pattern is the same, so they are decoded unsigned (0…65535) and differenced modulo 2**16.
        PacketId.LEFT_ENCODER_COUNTS: 2,
        PacketId.RIGHT_ENCODER_COUNTS: 2,
        # Packet 21: charging state, 1 byte (`CHARGING_STATES`); 25/26: battery charge and capacity, 2 bytes
        # unsigned, high byte first [mAh].
        PacketId.CHARGING_STATE: 1,
        PacketId.BATTERY_CHARGE: 2,
        PacketId.BATTERY_CAPACITY: 2,
    }
)
"""Data bytes per sensor packet."""

CHARGING_STATES: Mapping[int, str] = MappingProxyType(
    {
        0: "not charging",
        1: "reconditioning charging",
        2: "full charging",
        3: "trickle charging",
        4: "waiting",
        5: "charging fault",
    }
)
"""Packet 21's values (spec: "Charging State")."""

STREAM_HEADER = 19
"""First byte of every stream frame (spec: Stream, opcode 148)."""

STREAM_PERIOD_S = 0.015
"""The base sends one stream frame every 15 ms [s]."""

MAX_WHEEL_SPEED_MM_S = 500
"""Drive Direct accepts −500…500 mm/s per wheel [mm/s]."""

COUNTS_PER_REV = 508.8
"""Encoder counts per wheel revolution (spec: packets 43/44)."""

WHEEL_DIAMETER_MM = 72.0
"""Wheel diameter [mm] (spec: packets 43/44)."""

WHEEL_BASE_MM = 235.0
"""Distance between the wheels [mm] (spec: "Roomba Physical Dimensions")."""

MM_PER_COUNT = math.pi * WHEEL_DIAMETER_MM / COUNTS_PER_REV
"""Wheel travel per encoder count [mm] (≈ 0.4446 mm)."""

_COUNTS_MODULUS = 1 << 16


def clamp_mm_s(requested_mm_s: int) -> int:
    """The wheel speed Drive Direct will actually send: `requested_mm_s` clamped to ±500 mm/s.

    A clamp is logged as a warning with the requested and the sent value.

    Args:
        requested_mm_s: requested wheel speed [mm/s].

    Returns:
        The speed that goes on the wire [mm/s].
    """
    sent = max(-MAX_WHEEL_SPEED_MM_S, min(MAX_WHEEL_SPEED_MM_S, requested_mm_s))
    if sent != requested_mm_s:
        logger.warning(
            "wheel speed %d mm/s is outside ±%d mm/s: sending %d", requested_mm_s, MAX_WHEEL_SPEED_MM_S, sent
        )
    return sent


def drive_direct(left_mm_s: int, right_mm_s: int) -> bytes:
    """Drive Direct (145): `[145][right hi][right lo][left hi][left lo]`, signed 16-bit big-endian.

    The RIGHT wheel comes first on the wire. Speeds are clamped to ±500 mm/s (see `clamp_mm_s`, which gives
    the value sent). The base's speed controller resolves about 28.5 mm/s, so small speeds are coarse.
    Available in modes: Safe or Full (ignored in Passive).

    Args:
        left_mm_s: left wheel speed [mm/s], positive forward.
        right_mm_s: right wheel speed [mm/s], positive forward.

    Returns:
        The 5-byte command.
    """
    right = clamp_mm_s(right_mm_s).to_bytes(2, "big", signed=True)
    left = clamp_mm_s(left_mm_s).to_bytes(2, "big", signed=True)
    return bytes([Opcode.DRIVE_DIRECT]) + right + left


def stream_request(packet_ids: Iterable[int]) -> bytes:
    """Stream (148): `[148][n][id 1]…[id n]`: the base then sends a frame of those packets every 15 ms.

    Args:
        packet_ids: sensor packet ids, in the order they will appear in each frame.

    Returns:
        The command.

    Raises:
        ValueError: an id is not a byte, or more than 255 ids.
    """
    ids = list(packet_ids)
    if len(ids) > 255 or any(not 0 <= i <= 255 for i in ids):
        msg = f"stream request needs at most 255 packet ids in 0…255, got {ids!r}"
        raise ValueError(msg)
    return bytes([Opcode.STREAM, len(ids), *ids])


def pause_resume_stream(resume: bool) -> bytes:
    """Pause/Resume Stream (150): `[150][1]` resumes, `[150][0]` pauses; the packet list is kept.

    Args:
        resume: True to resume the stream, False to pause it.

    Returns:
        The 2-byte command.
    """
    return bytes([Opcode.PAUSE_RESUME_STREAM, 1 if resume else 0])


def checksum(frame_without_checksum: bytes) -> int:
    """The checksum byte that makes every byte of a stream frame, header included, sum to 0 mod 256.

    Args:
        frame_without_checksum: `[19][N][id][data]…` without its last byte.

    Returns:
        The checksum byte (0…255).
    """
    return -sum(frame_without_checksum) & 0xFF


@dataclass(frozen=True)
class StreamFrame:
    """One validated stream frame of packets 43 and 44 (and 21, 25, 26 when requested).

    Attributes:
        left_counts: left encoder counts, 0…65535, rolling over [counts].
        right_counts: right encoder counts, 0…65535, rolling over [counts].
        charging_state: packet 21 (`CHARGING_STATES`), None when not requested.
        charge_mah: packet 25, the battery's charge [mAh], None when not requested.
        capacity_mah: packet 26, its estimated capacity [mAh], None when not requested.
    """

    left_counts: int
    right_counts: int
    charging_state: int | None = None
    charge_mah: int | None = None
    capacity_mah: int | None = None


class StreamParser:
    """Finds stream frames `[19][N][id][data]…[checksum]` in a byte stream, in any chunking.

    A candidate frame must match the expected layout byte by byte (N, then each packet id at its offset),
    so a stray 19 in garbage is rejected as soon as the next byte disagrees, without waiting for N bytes.
    A candidate with the right layout but a wrong checksum counts in `checksum_errors`; the parser then
    drops its header byte and rescans from the next byte, because the 19 may have been garbage and the real
    frame may start inside it. Every byte skipped while looking for a header counts in `garbage_bytes`
    (this includes the body of a frame rejected for its checksum).

    Attributes:
        frames: frames returned so far.
        checksum_errors: candidate frames whose bytes did not sum to 0 mod 256.
        garbage_bytes: bytes skipped while resynchronising.
    """

    def __init__(
        self, packet_ids: tuple[PacketId, ...] = (PacketId.LEFT_ENCODER_COUNTS, PacketId.RIGHT_ENCODER_COUNTS)
    ) -> None:
        """Prepare for frames holding `packet_ids` in this order (the order of the stream request).

        Args:
            packet_ids: the requested packets; both encoder packets must be among them.

        Raises:
            ValueError: a packet id is missing from `PACKET_SIZES`, or an encoder packet is missing.
        """
        unknown = [i for i in packet_ids if i not in PACKET_SIZES]
        if unknown or {PacketId.LEFT_ENCODER_COUNTS, PacketId.RIGHT_ENCODER_COUNTS} - set(packet_ids):
            known = sorted(int(i) for i in PACKET_SIZES)
            msg = f"StreamParser needs packets 43 and 44 and decodes {known} only, got {[int(i) for i in packet_ids]!r}"
            raise ValueError(msg)
        self._ids = packet_ids
        # The fixed bytes of a frame, by offset: the header, N, and each packet id.
        template = {0: STREAM_HEADER}
        offset = 2
        for pid in packet_ids:
            template[offset] = int(pid)
            offset += 1 + PACKET_SIZES[pid]
        template[1] = offset - 2
        self._template = template
        self._frame_len = offset + 1  # + checksum
        self._buf = bytearray()
        self.frames = 0
        self.checksum_errors = 0
        self.garbage_bytes = 0

    def clear(self) -> None:
        """Drop buffered bytes of an incomplete frame (after a reconnect); the counters are kept."""
        self._buf.clear()

    def feed(self, data: bytes) -> list[StreamFrame]:
        """Add received bytes and return the frames they complete, in order.

        Args:
            data: bytes as read from the port, any chunking.

        Returns:
            The validated frames completed by `data` (possibly none).
        """
        self._buf.extend(data)
        out: list[StreamFrame] = []
        buf = self._buf
        while buf:
            start = buf.find(STREAM_HEADER)
            if start < 0:
                self.garbage_bytes += len(buf)
                buf.clear()
                break
            if start:
                self.garbage_bytes += start
                del buf[:start]
            if not self._matches_layout(buf):
                self.garbage_bytes += 1
                del buf[0]
                continue
            if len(buf) < self._frame_len:
                break  # a plausible frame, not all here yet
            frame = bytes(buf[: self._frame_len])
            if sum(frame) & 0xFF:
                self.checksum_errors += 1
                logger.debug("stream frame with a bad checksum: %s", frame.hex(" "))
                del buf[0]
                continue
            del buf[: self._frame_len]
            out.append(self._decode(frame))
            self.frames += 1
        return out

    def _matches_layout(self, buf: bytearray) -> bool:
        """Whether the bytes received so far agree with the expected frame layout."""
        return all(buf[k] == v for k, v in self._template.items() if k < len(buf))

    def _decode(self, frame: bytes) -> StreamFrame:
        values: dict[PacketId, int] = {}
        offset = 2
        for pid in self._ids:
            size = PACKET_SIZES[pid]
            values[pid] = int.from_bytes(frame[offset + 1 : offset + 1 + size], "big", signed=False)
            offset += 1 + size
        return StreamFrame(
            left_counts=values[PacketId.LEFT_ENCODER_COUNTS],
            right_counts=values[PacketId.RIGHT_ENCODER_COUNTS],
            charging_state=values.get(PacketId.CHARGING_STATE),
            charge_mah=values.get(PacketId.BATTERY_CHARGE),
            capacity_mah=values.get(PacketId.BATTERY_CAPACITY),
        )


class EncoderOdometry:
    """Cumulative travel of one wheel from its rolling 16-bit encoder counts.

    Successive counts are differenced modulo 2**16 and the difference taken in −32768…32767, so rollover works
    in both directions as long as the wheel turns fewer than 32768 counts (≈ 14.6 m) between two samples;
    at 500 mm/s and one frame every 15 ms it turns about 17. The first sample sets the origin.

    Attributes:
        counts: cumulative counts since the first sample (signed, unbounded) [counts].
    """

    def __init__(self, mm_per_count: float = MM_PER_COUNT) -> None:
        """Start with no origin.

        Args:
            mm_per_count: wheel travel per count [mm].
        """
        self._mm_per_count = mm_per_count
        self._last: int | None = None
        self.counts = 0

    @property
    def travel_mm(self) -> float:
        """Wheel travel since the first sample [mm], positive forward."""
        return self.counts * self._mm_per_count

    def rebase(self) -> None:
        """Take the next sample as a new origin, keeping the travel so far (after a reconnect or a reboot)."""
        self._last = None

    def update(self, raw_counts: int) -> float:
        """Feed the next raw reading and return the cumulative travel.

        Args:
            raw_counts: encoder counts as sent by the base, 0…65535 [counts].

        Returns:
            Wheel travel since the first sample [mm].

        Raises:
            ValueError: `raw_counts` is not in 0…65535.
        """
        if not 0 <= raw_counts < _COUNTS_MODULUS:
            msg = f"encoder counts must be in 0…65535, got {raw_counts}"
            raise ValueError(msg)
        if self._last is not None:
            delta = (raw_counts - self._last) % _COUNTS_MODULUS
            if delta >= _COUNTS_MODULUS // 2:
                delta -= _COUNTS_MODULUS
            self.counts += delta
        self._last = raw_counts
        return self.travel_mm
