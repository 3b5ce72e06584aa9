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
