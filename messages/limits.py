"""How large each bus message may be: what every subscriber and the recorder refuse unread beyond it.

Each cap is tens of times the largest message of its type a run of the assembly task produced (measured on a
demo log: a schedule 5.1 kB, a plan 2.9 kB, a tracker frame 0.4 kB, an event 0.2 kB), so no honest message comes
near it, and one identity cannot make every reader parse, or the log keep, megabytes per message. A type without
a cap here (or a payload of no known type) gets `DEFAULT_MAX_BYTES`.
"""

from __future__ import annotations

KIB = 1024

MAX_BYTES: dict[str, int] = {
    "TrackerFrame": 16 * KIB,
    "Schedule": 256 * KIB,
    "WheelCommand": 8 * KIB,
    "Event": 8 * KIB,
    "Estimate": 16 * KIB,
    "BaseStatus": 8 * KIB,
    "EStop": 4 * KIB,
    "Plan": 512 * KIB,
    "Liveliness": 4 * KIB,
    "SerialTraffic": 16 * KIB,
    "ContactForces": 4 * KIB,
    "ScenarioDigest": 16 * KIB,
    "ClockProbe": 1 * KIB,
    "ClockEcho": 1 * KIB,
}
DEFAULT_MAX_BYTES = 64 * KIB
"""The cap of a payload whose type has none above (or that names no type of ours)."""


def max_bytes(type_name: str) -> int:
    """The largest payload of type `type_name` a reader takes [bytes]."""
    return MAX_BYTES.get(type_name, DEFAULT_MAX_BYTES)


MAX_RATE: dict[str, tuple[float, float]] = {
    "TrackerFrame": (20_000.0, 20_000.0),
    "WheelCommand": (20_000.0, 20_000.0),
    "SerialTraffic": (50_000.0, 50_000.0),
    "ContactForces": (20_000.0, 20_000.0),
    "Estimate": (5_000.0, 10_000.0),
    "Event": (5_000.0, 10_000.0),
    "BaseStatus": (1_000.0, 2_000.0),
    "Schedule": (1_000.0, 2_000.0),
    "EStop": (100.0, 200.0),
    "Plan": (100.0, 200.0),
    "ScenarioDigest": (100.0, 200.0),
    "ClockProbe": (100.0, 200.0),
    "ClockEcho": (100.0, 200.0),
}
"""Messages a second (and the burst) a subscriber takes of each type on one key, that is from one identity.
Frames and commands come at 100 Hz of cell time, 2 000 a second of wall at the demo's 20× and 10 000 at the
fastest sim clock the coordinator allows (100×): the limits sit above that; the rest far above any honest rate."""
DEFAULT_MAX_RATE = (1_000.0, 2_000.0)


def max_rate(type_name: str) -> tuple[float, float]:
    """(messages per second, burst) a subscriber takes of `type_name` on one key."""
    return MAX_RATE.get(type_name, DEFAULT_MAX_RATE)


class TokenBucket:
    """Up to `burst` tokens, refilled at `rate` a second: the one rate limit of the subscribers' gates and the
    recorder's admission. Pure: the time is passed in [s, any monotonic clock]."""

    __slots__ = ("burst", "rate", "t_s", "tokens")

    def __init__(self, rate: float, burst: float, now_s: float) -> None:
        self.rate, self.burst, self.tokens, self.t_s = rate, burst, burst, now_s

    def refill(self, now_s: float) -> float:
        """The tokens there are at `now_s`."""
        self.tokens = min(self.burst, self.tokens + max(0.0, now_s - self.t_s) * self.rate)
        self.t_s = max(self.t_s, now_s)
        return self.tokens

    def take(self, now_s: float, amount: float = 1.0) -> bool:
        """Take `amount` tokens if there are as many at `now_s`."""
        if self.refill(now_s) < amount:
            return False
        self.tokens -= amount
        return True
