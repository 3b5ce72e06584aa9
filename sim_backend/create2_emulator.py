"""A byte-level iRobot Create 2 on a pseudo-terminal, so the real serial driver runs against it unchanged.

This is a SECOND implementation of the Open Interface subset Tandem uses, written from the public OI spec
("iRobot Create 2 Open Interface (OI) Specification based on the iRobot Roomba 600"), not from
`drivers/create2/oi.py`: importing the driver's codec would make the emulator agree with the driver's bugs.

What it models:
    * modes: Off → Start (128) → Passive → Safe (131) / Full (132); Stop (173) and Reset (7) → Off. Off
      ignores everything but Start. Leaving Safe/Full for Passive or Off stops the wheels (an emulator choice:
      Passive cannot command actuators).
    * Drive Direct (145) `[right hi][right lo][left hi][left lo]`, signed 16-bit big-endian mm/s, clamped to
      ±500; acted on in Safe and Full only.
    * Stream (148) `[n][ids…]` for packets 43 and 44 (encoder counts, 2 bytes, high byte first, rolling over
      at 2**16) and 21, 25, 26 (charging state, 1 byte; battery charge and capacity, 2 bytes unsigned [mAh],
      a battery that does not drain): a frame `[19][N][id][data]…[checksum]` every 15 ms whose bytes sum to
      0 mod 256; Pause/Resume Stream (150) `[0|1]`. Other packet ids are left out of the frames (logged).
    * a base switched off (`switch_off`): it answers nothing, not even Start.
What it does not: sensors other than the encoders and the battery, Safe mode's cliff/wheel-drop reflexes, the boot
text after Reset, baud-rate changes, songs, LEDs.

The world is bound through two callables: `on_wheels(left_m_s, right_m_s)` when the commanded speeds change,
and `wheel_travel() -> (left_m, right_m)` read for every frame. Both are called from the emulator's thread.
Without `wheel_travel` the emulator integrates its own wheel travel from the commanded speeds on its clock
(standalone mode, for trying `tandem drive` without a world).
"""

from __future__ import annotations

import errno
import logging
import math
import os
import select
import threading
import time
import tty
from collections.abc import Callable
from enum import StrEnum
from types import TracebackType
from typing import Self

logger = logging.getLogger(__name__)

# --- OI facts, from the spec's command and sensor-packet tables -------------------------------------------
_START = 128
_RESET = 7
_STOP = 173
_SAFE = 131
_FULL = 132
_DRIVE_DIRECT = 145
_STREAM = 148
_PAUSE_RESUME_STREAM = 150
# Data bytes after each fixed-length opcode (Stream's length is in its first data byte).
_DATA_BYTES = {_START: 0, _RESET: 0, _STOP: 0, _SAFE: 0, _FULL: 0, _DRIVE_DIRECT: 4, _PAUSE_RESUME_STREAM: 1}
_FRAME_HEADER = 19
_ENCODER_PACKETS = {43: "left", 44: "right"}  # packet id → wheel; 2 data bytes each
_CHARGING_STATE, _BATTERY_CHARGE, _BATTERY_CAPACITY = 21, 25, 26
_EMULATED_PACKETS = {*_ENCODER_PACKETS, _CHARGING_STATE, _BATTERY_CHARGE, _BATTERY_CAPACITY}
BATTERY_CAPACITY_MAH = 2696
"""The emulated battery's capacity [mAh] (an emulator choice: a new Create 2 pack's rating is about that)."""
_SPEED_LIMIT_MM_S = 500
_COUNTS_PER_TURN = 508.8
_WHEEL_DIAMETER_MM = 72.0
_STREAM_PERIOD_S = 0.015

WheelCallback = Callable[[float, float], None]
"""Called with the commanded (left, right) wheel speeds [m/s] when they change."""

TravelSource = Callable[[], tuple[float, float]]
"""Returns the cumulative (left, right) wheel travel [m], positive forward."""


class OIMode(StrEnum):
    """Open Interface modes."""

    OFF = "off"
    PASSIVE = "passive"
    SAFE = "safe"
    FULL = "full"


class Create2Emulator:
    """An emulated Create 2 at the slave end of a pseudo-terminal (`port`), served by a daemon thread.

    Use as a context manager, or call `close()`: it stops the thread and closes both ends, after which a
    driver's reads and writes on `port` fail as on an unplugged cable.

    Attributes:
        port: the slave device path to open (e.g. `/dev/pts/7`).
        unknown_bytes: received bytes that were not an OI opcode this emulator knows (dropped).
        dropped_bytes: bytes not written because nobody read the port and the pty buffer was full.
    """

    def __init__(
        self,
        on_wheels: WheelCallback | None = None,
        wheel_travel: TravelSource | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
        stream_period_s: float = _STREAM_PERIOD_S,
    ) -> None:
        """Open the pty and start serving it.

        Args:
            on_wheels: called with the new commanded (left, right) speeds [m/s] when they change.
            wheel_travel: the world's cumulative (left, right) wheel travel [m]; None integrates the
                commanded speeds instead (standalone mode).
            clock: monotonic time [s] for the stream cadence and the standalone integration.
            stream_period_s: time between stream frames [s] (the Create 2's is 15 ms).
        """
        self._on_wheels = on_wheels
        self._wheel_travel = wheel_travel
        self._clock = clock
        self._period_s = stream_period_s
        self._master, self._slave = os.openpty()
        try:
            # Raw: no echo (the emulator would read its own frames back) and no byte translation.
            tty.setraw(self._slave)
            os.set_blocking(self._master, False)  # a full buffer drops bytes, as a real line would
            self.port = os.ttyname(self._slave)
            self._wake_r, self._wake_w = os.pipe()
        except OSError:
            os.close(self._master)
            os.close(self._slave)
            raise
        self._cond = threading.Condition()
        self._closing = False
        self._closed = False
        self._thread_error: BaseException | None = None
        # State below is written by the emulator thread under `_cond` and read by callers under it.
        self._rx = bytearray()
        self._received: list[tuple[int, bytes]] = []
        self.drives = 0  # Drive Direct commands received and acted on (the sim host waits for them, `wait_for_drives`)
        self._received_ns: list[int] = []
        self._mode = OIMode.OFF
        self._speeds_mm_s = (0, 0)  # (left, right)
        self._own_travel_m = [0.0, 0.0]
        self._t_integrated = clock()
        self._stream_ids: tuple[int, ...] = ()
        self._stream_paused = False
        self._next_frame_s: float | None = None
        self._pending_garbage = bytearray()
        self._corrupt_next = False
        self._frames_sent = 0
        self._switched_off = False
        self.battery_mah = round(0.9 * BATTERY_CAPACITY_MAH)  # what packet 25 reports (settable)
        self.unknown_bytes = 0
        self.dropped_bytes = 0
        self._thread = threading.Thread(target=self._serve, name=f"create2-emulator {self.port}", daemon=True)
        self._thread.start()

    # -- observation ---------------------------------------------------------------------------------------

    @property
    def mode(self) -> OIMode:
        """The OI mode."""
        with self._cond:
            return self._mode

    @property
    def wheel_speeds_mm_s(self) -> tuple[int, int]:
        """Commanded (left, right) wheel speeds [mm/s]."""
        with self._cond:
            return self._speeds_mm_s

    @property
    def stream_ids(self) -> tuple[int, ...]:
        """Packet ids in each stream frame (empty when no stream is set up)."""
        with self._cond:
            return self._stream_ids

    @property
    def frames_sent(self) -> int:
        """Stream frames written so far."""
        with self._cond:
            return self._frames_sent

    @property
    def received(self) -> list[tuple[int, bytes]]:
        """Every complete command received, in order: (opcode, data bytes)."""
        with self._cond:
            return list(self._received)

    @property
    def received_ns(self) -> list[int]:
        """When each command of `received` was read [ns; `time.monotonic_ns`, system-wide on Linux]."""
        with self._cond:
            return list(self._received_ns)

    def count(self, opcode: int) -> int:
        """How many commands with `opcode` were received."""
        with self._cond:
            return sum(1 for op, _ in self._received if op == opcode)

    def travel_m(self) -> tuple[float, float]:
        """The (left, right) wheel travel the encoders report [m]: the world's, or the integrated one."""
        if self._wheel_travel is not None:
            return self._wheel_travel()
        with self._cond:
            self._integrate(self._clock())
            return self._own_travel_m[0], self._own_travel_m[1]

    def wait_for(self, opcode: int, count: int = 1, timeout_s: float = 2.0) -> bool:
        """Wait until `count` commands with `opcode` were received in all.

        Args:
            opcode: the OI opcode.
            count: how many in total.
            timeout_s: longest wait [s; real time].

        Returns:
            Whether they arrived in time.
        """
        with self._cond:
            return self._cond.wait_for(
                lambda: sum(1 for op, _ in self._received if op == opcode) >= count, timeout=timeout_s
            )

    def wait_for_drives(self, count: int, timeout_s: float) -> bool:
        """Wait until `count` Drive Direct commands were received in all, each handed to `on_wheels` if it changed
        the speeds.

        Args:
            count: total Drive Directs.
            timeout_s: longest wait [s; real time] (0: just look).

        Returns:
            Whether they arrived in time.
        """
        with self._cond:
            return self._cond.wait_for(lambda: self.drives >= count, timeout=timeout_s)

    def wait_for_frames(self, count: int, timeout_s: float = 2.0) -> bool:
        """Wait until `count` stream frames were written in all.

        Args:
            count: total frames.
            timeout_s: longest wait [s; real time].

        Returns:
            Whether they were written in time.
        """
        with self._cond:
            return self._cond.wait_for(lambda: self._frames_sent >= count, timeout=timeout_s)

    # -- fault injection -----------------------------------------------------------------------------------

    def inject(self, data: bytes) -> None:
        """Write `data` raw into the stream, just before the next frame (line noise, a boot message …)."""
        with self._cond:
            self._pending_garbage.extend(data)

    def power_off(self) -> None:
        """Switch the base off with its port left open: no more sensor frames, no motion (what a lab sees when a
        battery dies or someone presses the power button; the OI's own Stop does the same)."""
        with self._cond:
            self._integrate(self._clock())
            self._mode = OIMode.OFF
            self._speeds_mm_s = (0, 0)

    def switch_off(self) -> None:
        """Switch the base off for good: it sends nothing and ignores every byte, Start included (a base whose
        power switch is off, or whose battery is flat, on a live serial adapter)."""
        with self._cond:
            self._integrate(self._clock())
            self._switched_off = True
            self._mode = OIMode.OFF
            self._speeds_mm_s = (0, 0)
            self._stream_ids = ()
            self._next_frame_s = None

    def corrupt_next_checksum(self) -> None:
        """Send the next frame with its checksum off by one."""
        with self._cond:
            self._corrupt_next = True

    # -- lifecycle -----------------------------------------------------------------------------------------

    def close(self) -> None:
        """Stop the thread and close both ends of the pty. Idempotent.

        Raises:
            RuntimeError: the emulator thread had failed (e.g. a callback raised); the cause is chained.
        """
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._closing = True
        try:
            os.write(self._wake_w, b"x")
            self._thread.join(timeout=2.0)
        finally:
            for fd in (self._master, self._slave, self._wake_r, self._wake_w):
                os.close(fd)
        if self._thread_error is not None:
            msg = f"the Create 2 emulator on {self.port} failed: {self._thread_error!r}"
            raise RuntimeError(msg) from self._thread_error

    def __enter__(self) -> Self:
        """Use as `with Create2Emulator() as emu:`."""
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        """Close the emulator."""
        self.close()

    # -- the thread ----------------------------------------------------------------------------------------

    def _serve(self) -> None:
        try:
            while not self._closing:
                with self._cond:
                    due = self._next_frame_s
                now = self._clock()
                timeout = self._period_s if due is None else min(max(due - now, 0.0), self._period_s)
                ready, _, _ = select.select([self._master, self._wake_r], [], [], timeout)
                if self._wake_r in ready:
                    break
                if self._master in ready:
                    try:
                        data = os.read(self._master, 4096)
                    except BlockingIOError:
                        data = b""
                    self._receive(data)
                self._tick()
        except BaseException as err:  # reported by close(): a silently dead thread would be worse
            logger.exception("Create 2 emulator on %s stopped", self.port)
            self._thread_error = err

    def _receive(self, data: bytes) -> None:
        """Split received bytes into commands and execute the complete ones."""
        with self._cond:
            if self._switched_off:
                return
        self._rx.extend(data)
        rx = self._rx
        while rx:
            op = rx[0]
            if op == _STREAM:
                if len(rx) < 2:
                    return
                need = 2 + rx[1]
            elif op in _DATA_BYTES:
                need = 1 + _DATA_BYTES[op]
            else:
                with self._cond:
                    self.unknown_bytes += 1
                del rx[0]
                continue
            if len(rx) < need:
                return
            command = bytes(rx[:need])
            del rx[:need]
            self._execute(command[0], command[1:])

    def _execute(self, op: int, data: bytes) -> None:
        now = self._clock()
        with self._cond:
            self._received.append((op, data))
            self._received_ns.append(time.monotonic_ns())
            self._cond.notify_all()
            old_speeds = self._speeds_mm_s
            self._integrate(now)
            if self._mode is OIMode.OFF and op != _START:
                if op == _DRIVE_DIRECT:  # received, and without effect
                    self.drives += 1
                return  # Off mode listens for Start only
            if op == _START:
                self._mode = OIMode.PASSIVE
                self._speeds_mm_s = (0, 0)
            elif op in (_STOP, _RESET):
                self._mode = OIMode.OFF
                self._speeds_mm_s = (0, 0)
                self._stream_ids = ()
                self._next_frame_s = None
            elif op == _SAFE:
                self._mode = OIMode.SAFE
            elif op == _FULL:
                self._mode = OIMode.FULL
            elif op == _DRIVE_DIRECT:
                if self._mode in (OIMode.SAFE, OIMode.FULL):
                    right = int.from_bytes(data[0:2], "big", signed=True)
                    left = int.from_bytes(data[2:4], "big", signed=True)
                    self._speeds_mm_s = (_clamp(left), _clamp(right))
            elif op == _STREAM:
                requested = tuple(data[1:])
                unsupported = [i for i in requested if i not in _EMULATED_PACKETS]
                if unsupported:
                    logger.warning("emulator: packets %s are not emulated and are left out of frames", unsupported)
                self._stream_ids = tuple(i for i in requested if i in _EMULATED_PACKETS)
                self._stream_paused = False
                self._next_frame_s = now + self._period_s
            elif op == _PAUSE_RESUME_STREAM:
                self._stream_paused = data[0] == 0
                if not self._stream_paused and self._stream_ids:
                    self._next_frame_s = now + self._period_s
            new_speeds = self._speeds_mm_s
        if new_speeds != old_speeds and self._on_wheels is not None:
            self._on_wheels(new_speeds[0] / 1000.0, new_speeds[1] / 1000.0)
        if op == _DRIVE_DIRECT:
            # Counted once the world has the speeds: whoever waits for a command (`wait_for_drives`) finds it there.
            with self._cond:
                self.drives += 1
                self._cond.notify_all()

    def _tick(self) -> None:
        """Write pending garbage, and a frame when one is due."""
        now = self._clock()
        with self._cond:
            self._integrate(now)
            out = bytes(self._pending_garbage)
            self._pending_garbage.clear()
            due = self._next_frame_s
            frame_due = (
                due is not None
                and now >= due
                and bool(self._stream_ids)
                and not self._stream_paused
                and self._mode is not OIMode.OFF
            )
            ids = self._stream_ids
        if frame_due:
            out += self._frame(ids)
        if out:
            self._send(out)
        if frame_due:
            with self._cond:
                self._frames_sent += 1
                assert self._next_frame_s is not None
                self._next_frame_s += self._period_s
                if self._next_frame_s <= now:  # fell behind (a slow machine): resume the cadence, no burst
                    self._next_frame_s = now + self._period_s
                self._cond.notify_all()

    def _frame(self, ids: tuple[int, ...]) -> bytes:
        """`[19][N][id][data]…[checksum]` with the encoder counts of the current travel and the battery."""
        left_m, right_m = self.travel_m()
        counts_per_m = 1000.0 * _COUNTS_PER_TURN / (math.pi * _WHEEL_DIAMETER_MM)
        body = bytearray()
        for pid in ids:
            if pid == _CHARGING_STATE:
                body += bytes([pid, 0])  # not charging
                continue
            if pid in _ENCODER_PACKETS:
                travel_m = left_m if _ENCODER_PACKETS[pid] == "left" else right_m
                value = round(travel_m * counts_per_m) % 65536
            else:
                value = max(0, min(65535, self.battery_mah if pid == _BATTERY_CHARGE else BATTERY_CAPACITY_MAH))
            body += bytes([pid, value >> 8, value & 0xFF])
        frame = bytearray([_FRAME_HEADER, len(body)]) + body
        check = (256 - sum(frame) % 256) % 256
        with self._cond:
            if self._corrupt_next:
                check = (check + 1) % 256
                self._corrupt_next = False
        frame.append(check)
        return bytes(frame)

    def _send(self, data: bytes) -> None:
        try:
            written = os.write(self._master, data)
        except BlockingIOError:
            written = 0
        except OSError as err:
            if err.errno != errno.EIO:  # EIO: no slave end open anywhere; the bytes are simply lost
                raise
            written = 0
        if written < len(data):
            with self._cond:
                self.dropped_bytes += len(data) - written

    def _integrate(self, now: float) -> None:
        """Advance the standalone wheel travel to `now` at the commanded speeds (caller holds `_cond`)."""
        dt = now - self._t_integrated
        if dt > 0.0:
            self._own_travel_m[0] += self._speeds_mm_s[0] / 1000.0 * dt
            self._own_travel_m[1] += self._speeds_mm_s[1] / 1000.0 * dt
        self._t_integrated = now


def _clamp(speed_mm_s: int) -> int:
    return max(-_SPEED_LIMIT_MM_S, min(_SPEED_LIMIT_MM_S, speed_mm_s))
