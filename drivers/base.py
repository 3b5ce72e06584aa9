"""The interface every differential-drive base type implements (the Create 2 is the first).

The runtime holds a `DifferentialBase` and never a vendor class, so another base protocol, or the simulated
one, plugs in behind the same calls: the lifecycle (`wake`, `drive`, `stop`, `service`, `poll`, `close`),
`reconnect` with the back-off of `ReconnectBackoff`, the `counters`, and two class-level facts that need no
open port: `wheel_limits()` and `quantize()` (what a commanded speed becomes on the wire), which replay uses
to re-quantise a log through the base named in it. `drivers.registry` maps protocol names to these classes.
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from types import TracebackType
from typing import ClassVar, Literal, Self

from geometry.units import NS

BACKOFF_INITIAL_S = 0.1
"""First wait between failed reconnection attempts [s]; it doubles after each failure."""

BACKOFF_MAX_S = 2.0
"""Longest wait between reconnection attempts [s]."""


SerialTap = Callable[[str, bytes], None]
"""Called with ("tx", bytes) for every write and ("rx", bytes) for every read: the raw traffic a run log keeps."""

BaseMode = Literal["safe", "full"]
""""safe": the base keeps its own reflexes (cliff, wheel drop, charger); "full": they are off."""


class LinkState(StrEnum):
    """The driver's view of its link to the base."""

    CLOSED = "closed"  # not woken yet, or closed on purpose
    CONNECTED = "connected"  # port open and the base woken
    DISCONNECTED = "disconnected"  # the port failed; `reconnect` retries


@dataclass(frozen=True)
class OdometrySample:
    """Wheel travel reported by the base, from one sensor frame.

    Attributes:
        t_ns: when the driver decoded the frame [ns; the driver's injected clock].
        left_mm: left wheel travel since the first frame after `wake()` [mm], positive forward.
        right_mm: right wheel travel since the first frame after `wake()` [mm], positive forward.
    """

    t_ns: int
    left_mm: float
    right_mm: float


@dataclass(frozen=True)
class WheelLimits:
    """What a base accepts as a wheel speed command.

    Attributes:
        max_speed_m_s: the largest wheel speed magnitude sent [m/s]; larger commands are clamped to it.
        resolution_m_s: the step of the speed on the wire [m/s] (commands are rounded to a multiple of it).
    """

    max_speed_m_s: float
    resolution_m_s: float


@dataclass(frozen=True)
class Battery:
    """The base's battery, as the base reports it.

    Attributes:
        charge_mah: charge now [mAh].
        capacity_mah: estimated capacity [mAh] (0 when the base does not know it).
        charging: the base's charging state in words (`not charging`, `trickle charging` …).
    """

    charge_mah: int
    capacity_mah: int
    charging: str

    @property
    def fraction(self) -> float:
        """Charge over capacity, 0…1 (NaN when the capacity is unknown)."""
        return min(1.0, self.charge_mah / self.capacity_mah) if self.capacity_mah > 0 else float("nan")


@dataclass(frozen=True)
class BaseCounters:
    """A driver's counters since construction (what the daemon's `BaseStatus` and `tandem drive` report).

    Attributes:
        frames: valid sensor frames received.
        checksum_errors: sensor frames rejected for a bad checksum.
        garbage_bytes: received bytes skipped while resynchronising on the sensor stream.
        deadman_stops: zero-speed commands the driver sent because no fresh command came in time.
        disconnects: times the link was lost.
        reconnects: successful reconnections.
        reconnect_attempts: reconnection attempts, failed or not.
    """

    frames: int = 0
    checksum_errors: int = 0
    garbage_bytes: int = 0
    deadman_stops: int = 0
    disconnects: int = 0
    reconnects: int = 0
    reconnect_attempts: int = 0


class ReconnectBackoff:
    """When a lost link may be retried: at once after a loss, then exponentially less often.

    After each failed attempt the next is allowed `initial_s` later, the wait doubling up to `max_s`
    (0.1, 0.2, 0.4, 0.8, 1.6, 2, 2 … s by default). A loss or a success starts over at once, with the
    shortest wait. Time is the caller's [ns], so tests run it on a fake clock.

    Attributes:
        next_attempt_ns: earliest time of the next attempt [ns], None for "at once".
        wait_s: the wait that the next failure schedules [s].
    """

    def __init__(self, initial_s: float = BACKOFF_INITIAL_S, max_s: float = BACKOFF_MAX_S) -> None:
        """A back-off starting at `initial_s` [s], capped at `max_s` [s].

        Raises:
            ValueError: not 0 < initial_s <= max_s.
        """
        if not 0.0 < initial_s <= max_s:
            msg = f"back-off needs 0 < initial_s <= max_s, got initial_s {initial_s} s, max_s {max_s} s"
            raise ValueError(msg)
        self.initial_s = initial_s
        self.max_s = max_s
        self.wait_s = initial_s
        self.next_attempt_ns: int | None = None

    def reset(self) -> None:
        """After a loss or a success: the next attempt at once, the shortest wait after it fails."""
        self.wait_s = self.initial_s
        self.next_attempt_ns = None

    def allow_now(self) -> None:
        """The next attempt at once (something changed, e.g. a new port), keeping the current wait."""
        self.next_attempt_ns = None

    def due(self, now_ns: int) -> bool:
        """Whether an attempt may be made at `now_ns` [ns]."""
        return self.next_attempt_ns is None or now_ns >= self.next_attempt_ns

    def failed(self, now_ns: int) -> float:
        """An attempt at `now_ns` [ns] failed: schedule the next one.

        Returns:
            The wait until the next attempt [s].
        """
        wait_s = self.wait_s
        self.next_attempt_ns = now_ns + round(wait_s * NS)
        self.wait_s = min(2.0 * wait_s, self.max_s)
        return wait_s


class DifferentialBase(abc.ABC):
    """A differential-drive base behind a serial (or other) link.

    Not thread-safe: one control loop owns a driver. The context manager calls `close()`, which stops the
    base on every exit path.

    Attributes:
        PROTOCOL: the name this base type is registered under in `drivers.registry`.
    """

    PROTOCOL: ClassVar[str]

    # -- class-level facts: no port needed ----------------------------------------------------------------

    @classmethod
    @abc.abstractmethod
    def for_port(cls, port: str, *, mode: BaseMode = "safe", tap: SerialTap | None = None) -> Self:
        """A driver for the base on `port`, not yet woken (no I/O happens here).

        Args:
            port: device path or URL of the link.
            mode: "safe" keeps the base's own reflexes, "full" turns them off (bases without such modes
                ignore it).
            tap: sees the raw traffic, for the run log.
        """

    @classmethod
    @abc.abstractmethod
    def wheel_limits(cls) -> WheelLimits:
        """The base's wheel speed limit and the resolution of its speed commands."""

    @classmethod
    @abc.abstractmethod
    def quantize(cls, left_m_s: float, right_m_s: float) -> tuple[float, float]:
        """What `drive(left_m_s, right_m_s)` sends, without sending it: rounded and clamped as on the wire.

        Pure, so a replay can re-quantise recomputed commands exactly as the base named in the log did.

        Args:
            left_m_s: left wheel speed [m/s], positive forward.
            right_m_s: right wheel speed [m/s], positive forward.

        Returns:
            The speeds that go on the wire (left, right) [m/s].

        Raises:
            ValueError: a speed is not finite.
        """

    # -- the link -----------------------------------------------------------------------------------------

    @abc.abstractmethod
    def wake(self) -> None:
        """Open the link if needed, put the base in a mode that accepts drive commands, start its sensors.

        Raises:
            PortOpenError: the port could not be opened.
            PortLostError: the port failed while waking the base.
        """

    @abc.abstractmethod
    def drive(self, left_m_s: float, right_m_s: float) -> tuple[float, float]:
        """Command wheel ground speeds.

        Args:
            left_m_s: left wheel speed [m/s], positive forward.
            right_m_s: right wheel speed [m/s], positive forward.

        Returns:
            The speeds actually sent (left, right) [m/s]: `quantize(left_m_s, right_m_s)`.

        Raises:
            NotConnectedError: the driver is closed or has lost its port; nothing was sent.
            ValueError: a speed is not finite.
        """

    @abc.abstractmethod
    def stop(self) -> None:
        """Command zero wheel speed. Never raises on a lost port (there is nothing left to stop then)."""

    @abc.abstractmethod
    def service(self, now_ns: int) -> None:
        """Periodic housekeeping, e.g. the dead-man stop of a base that keeps its last command forever.

        Args:
            now_ns: current time [ns; the same clock as the driver's].
        """

    @abc.abstractmethod
    def poll(self) -> list[OdometrySample]:
        """Read what the base has sent since the last call, without blocking.

        Returns:
            The odometry samples decoded, oldest first (empty when nothing came or the port was lost).
        """

    @abc.abstractmethod
    def close(self) -> None:
        """Stop the base, leave its command mode and close the link. Idempotent; never raises on a lost port."""

    @abc.abstractmethod
    def reconnect(self, now_ns: int, port: str | None = None) -> bool:
        """Try to reopen a lost link and re-wake the base, no more often than a `ReconnectBackoff` allows.

        The first attempt after a loss happens at once; after each failure the next is allowed 0.1 s later,
        doubling up to 2 s. Calls before that time return False without touching the port. A successful
        reconnection leaves the base stopped.

        Args:
            now_ns: current time [ns; the driver's clock].
            port: a new device path (a USB adapter may come back under another name); a change of port
                allows an attempt at once.

        Returns:
            Whether the driver is connected.

        Raises:
            NotConnectedError: the driver was closed on purpose (or never woken): call `wake()`.
        """

    @property
    @abc.abstractmethod
    def state(self) -> LinkState:
        """The link state."""

    @property
    @abc.abstractmethod
    def counters(self) -> BaseCounters:
        """The driver's counters now."""

    @property
    def frames(self) -> int:
        """Valid sensor frames received since construction."""
        return self.counters.frames

    @property
    def battery(self) -> Battery | None:
        """The battery as of the newest sensor frame; None when the protocol reports none or none came yet."""
        return None

    @property
    def checksum_errors(self) -> int:
        """Sensor frames rejected for a bad checksum since construction."""
        return self.counters.checksum_errors

    @property
    def connected(self) -> bool:
        """Whether drive commands are accepted."""
        return self.state is LinkState.CONNECTED

    def __enter__(self) -> Self:
        """Use as `with driver:`; the base is stopped and the port closed on exit."""
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        """Close (stop the base) whatever happened inside the block."""
        self.close()
