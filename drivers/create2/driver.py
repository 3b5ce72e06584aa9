"""`Create2Driver`: an iRobot Create 2 base over a serial port (pyserial), behind `DifferentialBase`.

The bytes come from the pure codec in `drivers.create2.oi`; this module owns the port, the link state, the
dead-man stop and reconnection. Time is injected: `clock_ns` stamps drive commands and samples, and
`service(now_ns)` / `reconnect(now_ns)` take the current time from the caller, so tests run on a fake clock.
The class-level `wheel_limits()` and `quantize()` need no port: replay quantises through them.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from typing import ClassVar, Protocol, Self, get_args

import serial  # type: ignore[import-untyped]  # pyserial ships no type stubs

from drivers.base import (
    BACKOFF_INITIAL_S,
    BACKOFF_MAX_S,
    BaseCounters,
    BaseMode,
    Battery,
    DifferentialBase,
    LinkState,
    OdometrySample,
    ReconnectBackoff,
    SerialTap,
    WheelLimits,
)
from drivers.create2.oi import (
    BAUD_RATE,
    CHARGING_STATES,
    MAX_WHEEL_SPEED_MM_S,
    EncoderOdometry,
    Opcode,
    PacketId,
    StreamParser,
    clamp_mm_s,
    drive_direct,
    pause_resume_stream,
    stream_request,
)
from drivers.errors import NotConnectedError, PortLostError, PortOpenError
from geometry.units import NS

logger = logging.getLogger(__name__)

DEADMAN_S = 0.2
"""Default dead-man delay [s]: the base is stopped when no fresh drive command came for this long."""

WRITE_TIMEOUT_S = 1.0
"""A base that does not take 5 bytes in this long is treated as lost [s].

Not shorter: pyserial 3.5 checks its write deadline *after* a successful `os.write`, so a thread descheduled for
that long (a loaded machine, the GIL) raises "Write timeout" for bytes that were written. 0.2 s tripped in a
loaded sim run; 1 s did not.
"""

_READ_CHUNK = 4096
# One poll drains at most this many chunks, so a babbling port cannot hold the control loop.
_MAX_READS_PER_POLL = 16
_STREAM_IDS = (
    PacketId.LEFT_ENCODER_COUNTS,
    PacketId.RIGHT_ENCODER_COUNTS,
    PacketId.CHARGING_STATE,
    PacketId.BATTERY_CHARGE,
    PacketId.BATTERY_CAPACITY,
)


class SerialPort(Protocol):
    """The part of `serial.Serial` the driver uses (pyserial is untyped, so this types it here)."""

    def read(self, size: int = 1) -> bytes:
        """Up to `size` bytes; with timeout 0, what is available now."""
        ...

    def write(self, data: bytes, /) -> int | None:
        """Write all of `data` (or raise `serial.SerialException`)."""
        ...

    def flush(self) -> None:
        """Wait until everything written has been transmitted."""
        ...

    def reset_input_buffer(self) -> None:
        """Discard received, unread bytes."""
        ...

    def close(self) -> None:
        """Close the port."""
        ...


PortOpener = Callable[[str], SerialPort]
"""Opens a port by device path or pyserial URL; raises `PortOpenError`."""


def open_serial(port: str) -> SerialPort:
    """Open `port` (a device path or a pyserial URL such as `loop://`) at 115200 8N1, reads non-blocking.

    The port is opened exclusively (an advisory lock on POSIX), so two daemons cannot drive one base.

    Args:
        port: device path (e.g. `/dev/ttyUSB0`) or pyserial URL.

    Returns:
        The open port.

    Raises:
        PortOpenError: the port could not be opened, with the OS error.
    """
    try:
        opened: SerialPort = serial.serial_for_url(
            port, baudrate=BAUD_RATE, timeout=0, write_timeout=WRITE_TIMEOUT_S, exclusive=True
        )
    except (serial.SerialException, OSError, ValueError) as err:
        raise PortOpenError(port, str(err)) from err
    return opened


class Create2Driver(DifferentialBase):
    """An iRobot Create 2 on a serial port: Drive Direct out, encoder counts (packets 43/44) streamed in.

    Lifecycle: `wake()` opens the port and starts the OI; `drive()` every control tick; `poll()` and
    `service(now_ns)` every tick; `close()` (or the context manager) at the end.

    Safety: the Create 2 has no command timeout and keeps its last Drive Direct forever, so `service` sends a
    zero command once when no fresh `drive()` came within `deadman_s`. A port that fails on read or write
    marks the driver disconnected (nothing raises from `poll`, `service`, `stop`, `close`); `drive` then
    refuses with `NotConnectedError` until `reconnect` succeeds. A lost cable leaves the base executing its
    last command: only the base's own bumper/cliff reflexes (Safe mode) or a person can stop it then.

    Attributes:
        PROTOCOL: "create2", its name in `drivers.registry`.
        port: device path or pyserial URL (may change through `reconnect(port=...)`).
        deadman_stops: zero commands sent by the dead-man.
        disconnects: times the port was lost.
        reconnects: successful reconnections.
        reconnect_attempts: reconnection attempts, failed or not.
        last_error: the most recent port failure, if any.
    """

    PROTOCOL: ClassVar[str] = "create2"

    def __init__(
        self,
        port: str,
        *,
        mode: BaseMode = "safe",
        deadman_s: float = DEADMAN_S,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        opener: PortOpener = open_serial,
        tap: SerialTap | None = None,
    ) -> None:
        """Configure the driver; no I/O happens before `wake()`.

        Args:
            port: device path (e.g. `/dev/ttyUSB0`) or pyserial URL.
            mode: OI mode to drive in: "safe" keeps the base's cliff, wheel-drop and charger reflexes,
                "full" turns them off.
            deadman_s: stop the base when no drive command came for this long [s].
            clock_ns: monotonic clock [ns] stamping drive commands and odometry samples.
            opener: opens the port (injected for tests; default `open_serial`).
            tap: called with ("tx", bytes) for every write and ("rx", bytes) for every read: the raw serial
                traffic the run log keeps.

        Raises:
            ValueError: unknown mode, or `deadman_s` not > 0.
        """
        # Checked at run time too: a mode read from a scenario file reaches here untyped.
        if mode not in get_args(BaseMode):
            msg = f"mode must be 'safe' or 'full', got {mode!r}"
            raise ValueError(msg)
        if not (deadman_s > 0.0 and math.isfinite(deadman_s)):
            msg = f"deadman_s must be > 0 s, got {deadman_s}"
            raise ValueError(msg)
        self.port = port
        self.mode = mode
        self._mode_opcode = Opcode.SAFE if mode == "safe" else Opcode.FULL
        self._deadman_ns = round(deadman_s * NS)
        self._clock_ns = clock_ns
        self._opener = opener
        self._tap = tap
        self._serial: SerialPort | None = None
        self._state = LinkState.CLOSED
        self._parser = StreamParser(_STREAM_IDS)
        self._left = EncoderOdometry()
        self._right = EncoderOdometry()
        self._last_drive_ns: int | None = None
        self._battery: Battery | None = None
        self._moving = False  # the last command on the wire was non-zero: the dead-man is armed
        self._backoff = ReconnectBackoff(BACKOFF_INITIAL_S, BACKOFF_MAX_S)
        self.deadman_stops = 0
        self.disconnects = 0
        self.reconnects = 0
        self.reconnect_attempts = 0
        self.last_error: PortLostError | PortOpenError | None = None

    # -- DifferentialBase: class-level facts ------------------------------------------------------------

    @classmethod
    def for_port(cls, port: str, *, mode: BaseMode = "safe", tap: SerialTap | None = None) -> Self:
        """A driver for the Create 2 on `port` with the default dead-man and the system clock; no I/O yet.

        Args:
            port: device path (e.g. `/dev/ttyUSB0`) or pyserial URL.
            mode: OI mode to drive in ("safe" or "full").
            tap: sees the raw serial traffic.
        """
        return cls(port, mode=mode, tap=tap)

    @classmethod
    def wheel_limits(cls) -> WheelLimits:
        """±500 mm/s per wheel, in steps of 1 mm/s (Drive Direct's signed 16-bit mm/s)."""
        return WheelLimits(max_speed_m_s=MAX_WHEEL_SPEED_MM_S / 1000.0, resolution_m_s=0.001)

    @classmethod
    def quantize(cls, left_m_s: float, right_m_s: float) -> tuple[float, float]:
        """The speeds Drive Direct sends: rounded to mm/s, clamped to ±500 mm/s (a clamp is logged).

        Args:
            left_m_s: left wheel speed [m/s], positive forward.
            right_m_s: right wheel speed [m/s], positive forward.

        Returns:
            The speeds on the wire (left, right) [m/s], e.g. (0.1234, -0.7) -> (0.123, -0.5).

        Raises:
            ValueError: a speed is not finite.
        """
        left_mm_s, right_mm_s = cls._wire_mm_s(left_m_s, right_m_s)
        return left_mm_s / 1000.0, right_mm_s / 1000.0

    @staticmethod
    def _wire_mm_s(left_m_s: float, right_m_s: float) -> tuple[int, int]:
        """The Drive Direct speeds [mm/s] of a command [m/s]; the one place the rounding is spelled."""
        if not (math.isfinite(left_m_s) and math.isfinite(right_m_s)):
            msg = f"wheel speeds must be finite, got left {left_m_s} m/s, right {right_m_s} m/s"
            raise ValueError(msg)
        return clamp_mm_s(round(left_m_s * 1000.0)), clamp_mm_s(round(right_m_s * 1000.0))

    # -- DifferentialBase: the link ----------------------------------------------------------------------

    @property
    def state(self) -> LinkState:
        """The link state."""
        return self._state

    @property
    def frames(self) -> int:
        """Valid stream frames received since construction."""
        return self._parser.frames

    @property
    def checksum_errors(self) -> int:
        """Stream frames rejected for a bad checksum since construction."""
        return self._parser.checksum_errors

    @property
    def garbage_bytes(self) -> int:
        """Received bytes skipped while resynchronising on the stream header."""
        return self._parser.garbage_bytes

    @property
    def counters(self) -> BaseCounters:
        """The stream parser's, the dead-man's and the reconnection counters now."""
        return BaseCounters(
            frames=self._parser.frames,
            checksum_errors=self._parser.checksum_errors,
            garbage_bytes=self._parser.garbage_bytes,
            deadman_stops=self.deadman_stops,
            disconnects=self.disconnects,
            reconnects=self.reconnects,
            reconnect_attempts=self.reconnect_attempts,
        )

    @property
    def battery(self) -> Battery | None:
        """Packets 21, 25 and 26 of the newest stream frame (None before the first)."""
        return self._battery

    @property
    def left_mm(self) -> float:
        """Left wheel travel reported by the base since the first frame after `wake()` [mm]."""
        return self._left.travel_mm

    @property
    def right_mm(self) -> float:
        """Right wheel travel reported by the base since the first frame after `wake()` [mm]."""
        return self._right.travel_mm

    @property
    def next_attempt_ns(self) -> int | None:
        """Earliest time of the next reconnection attempt [ns; the driver's clock], None for "at once"."""
        return self._backoff.next_attempt_ns

    def wake(self) -> None:
        """Open the port if needed, then send Start, Safe (or Full), a stream request for packets 43 and 44
        (encoders) and 21, 25, 26 (battery),
        and a zero Drive Direct (a base left driving by a crashed process stops here).

        Raises:
            PortOpenError: the port could not be opened.
            PortLostError: the port failed while waking the base (the driver is then disconnected).
        """
        if self._serial is None:
            self._serial = self._opener(self.port)
        try:
            self._wake_base(self._serial)
        except (serial.SerialException, OSError) as err:
            lost = self._lose("write", err)
            raise lost from err
        self._state = LinkState.CONNECTED

    def drive(self, left_m_s: float, right_m_s: float) -> tuple[float, float]:
        """Send Drive Direct with the speeds rounded to mm/s and clamped to ±500 mm/s.

        Args:
            left_m_s: left wheel speed [m/s], positive forward.
            right_m_s: right wheel speed [m/s], positive forward.

        Returns:
            The speeds sent (left, right) [m/s].

        Raises:
            NotConnectedError: closed or disconnected (also when this very write found the port lost).
            ValueError: a speed is not finite.
        """
        left_mm_s, right_mm_s = self._wire_mm_s(left_m_s, right_m_s)  # ValueError first: a bug, not a link fault
        if self._state is not LinkState.CONNECTED:
            raise NotConnectedError(self.port, self._state.value)
        if not self._write(drive_direct(left_mm_s, right_mm_s)):
            raise NotConnectedError(self.port, self._state.value) from self.last_error
        self._last_drive_ns = self._clock_ns()
        self._moving = left_mm_s != 0 or right_mm_s != 0
        return left_mm_s / 1000.0, right_mm_s / 1000.0

    def stop(self) -> None:
        """Send Drive Direct 0, 0 (when connected)."""
        if self._state is LinkState.CONNECTED and self._write(drive_direct(0, 0)):
            self._moving = False

    def service(self, now_ns: int) -> None:
        """Dead-man: send zero speed once when the last non-zero command is `deadman_s` old or older.

        Args:
            now_ns: current time [ns; the clock given as `clock_ns`].
        """
        if not (self._moving and self._state is LinkState.CONNECTED and self._last_drive_ns is not None):
            return
        age_ns = now_ns - self._last_drive_ns
        if age_ns < self._deadman_ns:
            return
        if self._write(drive_direct(0, 0)):
            self._moving = False
            self.deadman_stops += 1
            logger.warning(
                "dead-man stop on %s: no drive command for %.3f s (limit %.3f s); sent zero speed",
                self.port,
                age_ns / NS,
                self._deadman_ns / NS,
            )

    def poll(self) -> list[OdometrySample]:
        """Read what arrived, without blocking, and decode it into odometry samples.

        Returns:
            One sample per valid frame, oldest first; empty when nothing came, when not connected, or when
            the port was found lost (the driver is then disconnected).
        """
        samples: list[OdometrySample] = []
        port = self._serial
        if port is None or self._state is not LinkState.CONNECTED:
            return samples
        for _ in range(_MAX_READS_PER_POLL):
            try:
                data = port.read(_READ_CHUNK)
            except (serial.SerialException, OSError) as err:
                self._lose("read", err)
                break
            if not data:
                break
            if self._tap is not None:
                self._tap("rx", data)
            t_ns = self._clock_ns()
            for frame in self._parser.feed(data):
                left = self._left.update(frame.left_counts)
                right = self._right.update(frame.right_counts)
                if frame.charge_mah is not None and frame.capacity_mah is not None:
                    state = CHARGING_STATES.get(frame.charging_state or 0, f"state {frame.charging_state}")
                    self._battery = Battery(frame.charge_mah, frame.capacity_mah, state)
                samples.append(OdometrySample(t_ns=t_ns, left_mm=left, right_mm=right))
        return samples

    def close(self) -> None:
        """Send zero speed, pause the stream, Stop (173), and close the port. Idempotent."""
        # Each write ends the sequence when the port fails: the rest could not get through either.
        if (
            self._state is LinkState.CONNECTED
            and self._write(drive_direct(0, 0))
            and self._write(pause_resume_stream(resume=False))
        ):
            self._write(bytes([Opcode.STOP]))
            self._drain()
        self._close_port()
        self._state = LinkState.CLOSED
        self._moving = False

    # -- reconnection ------------------------------------------------------------------------------------

    def reconnect(self, now_ns: int, port: str | None = None) -> bool:
        """Try to reopen a lost port and re-wake the base, with exponential back-off between attempts.

        The first attempt after a loss happens at once; after each failure the next is allowed
        `BACKOFF_INITIAL_S` later, doubling up to `BACKOFF_MAX_S` (0.1, 0.2, 0.4, 0.8, 1.6, 2, 2 … s; see
        `ReconnectBackoff`). Calls
        before that time return False without touching the port. On success the odometry takes the next
        frame as a new origin (the base may have rebooted), keeping the travel counted so far.

        Args:
            now_ns: current time [ns; the clock given as `clock_ns`].
            port: a new device path (a USB adapter may come back under another name); a change of port
                allows an attempt at once.

        Returns:
            Whether the driver is connected.

        Raises:
            NotConnectedError: the driver was closed on purpose (or never woken): call `wake()`.
        """
        if self._state is LinkState.CONNECTED:
            return True
        if self._state is LinkState.CLOSED:
            raise NotConnectedError(self.port, self._state.value)
        if port is not None and port != self.port:
            self.port = port
            self._backoff.allow_now()
        if not self._backoff.due(now_ns):
            return False
        self.reconnect_attempts += 1
        try:
            self._serial = self._opener(self.port)
            self._wake_base(self._serial)
        except PortOpenError as err:
            self.last_error = err
            self._close_port()
            self._schedule_retry(now_ns)
            return False
        except (serial.SerialException, OSError) as err:
            self.last_error = PortLostError(self.port, "write", str(err))
            self._close_port()
            self._schedule_retry(now_ns)
            return False
        self._state = LinkState.CONNECTED
        self.reconnects += 1
        self._backoff.reset()
        logger.warning("reconnected to the base on %s (attempt %d)", self.port, self.reconnect_attempts)
        return True

    # -- internals ---------------------------------------------------------------------------------------

    def _wake_base(self, port: SerialPort) -> None:
        """The wake sequence on an open port; raises what the port raises."""
        port.reset_input_buffer()  # bytes from before (an old stream, boot text) would only be garbage
        self._parser.clear()
        self._left.rebase()
        self._right.rebase()
        wake = (bytes([Opcode.START]), bytes([self._mode_opcode]), stream_request(_STREAM_IDS), drive_direct(0, 0))
        for data in wake:
            port.write(data)
            if self._tap is not None:
                self._tap("tx", data)
        self._moving = False

    def _write(self, data: bytes) -> bool:
        """Write `data`; on a port failure mark the driver disconnected and return False."""
        port = self._serial
        if port is None:
            return False
        try:
            port.write(data)
        except (serial.SerialException, OSError) as err:
            self._lose("write", err)
            return False
        if self._tap is not None:
            self._tap("tx", data)
        return True

    def _lose(self, operation: str, err: BaseException) -> PortLostError:
        """Record a lost port: disconnected, port closed, next reconnect attempt at once."""
        lost = PortLostError(self.port, operation, str(err))
        logger.warning("%s; drive commands refused until reconnect() succeeds", lost)
        self.last_error = lost
        self.disconnects += 1
        self._state = LinkState.DISCONNECTED
        self._moving = False
        self._backoff.reset()
        self._close_port()
        return lost

    def _schedule_retry(self, now_ns: int) -> None:
        wait_s = self._backoff.failed(now_ns)
        logger.info("reconnect to %s failed (%s); next attempt in %.1f s", self.port, self.last_error, wait_s)

    def _drain(self) -> None:
        """Let the last commands reach the base before the port closes (a closing port may drop its output)."""
        if self._serial is None:
            return
        try:
            self._serial.flush()
        except (serial.SerialException, OSError) as err:
            logger.debug("flushing %s failed: %s", self.port, err)

    def _close_port(self) -> None:
        port, self._serial = self._serial, None
        if port is None:
            return
        try:
            port.close()
        except (serial.SerialException, OSError) as err:
            # A dead port may fail to close; it is being dropped anyway, and the loss was already reported.
            logger.debug("closing %s failed: %s", self.port, err)
