"""Every base protocol by name: how to open a base of that type, and how it quantises without opening it.

The one list of protocols: `tandem daemon --protocol`, `tandem drive --protocol`, the scenario's
`[hardware].protocol` and replay's re-quantisation all read it. A second protocol is a module under
`drivers/` with a `DifferentialBase` subclass, plus one line in `_PROTOCOLS`.

Classes are imported on first use (`"module:Class"`), so listing the protocols, e.g. for a command's
`--help`, loads no serial library.
"""

from __future__ import annotations

import functools
import importlib
from collections.abc import Mapping
from types import MappingProxyType

from drivers.base import BaseMode, DifferentialBase, SerialTap, WheelLimits

_PROTOCOLS: Mapping[str, str] = MappingProxyType(
    {
        "create2": "drivers.create2.driver:Create2Driver",
        "ros2": "drivers.ros2.base:Ros2Base",
    }
)
"""Protocol name → `module:Class` of its `DifferentialBase`."""

DEFAULT_PROTOCOL = "create2"
"""The base of the paper's robots, and the only one the simulated backend emulates."""


class UnknownProtocolError(ValueError):
    """A protocol name that is not registered.

    Attributes:
        protocol: the name asked for.
    """

    def __init__(self, protocol: str) -> None:
        """Build the message with the registered names."""
        self.protocol = protocol
        super().__init__(f"unknown base protocol {protocol!r}; choose from: {', '.join(protocol_names())}")


def protocol_names() -> tuple[str, ...]:
    """The registered protocol names, sorted (for `choices=`)."""
    return tuple(sorted(_PROTOCOLS))


@functools.cache
def base_class(protocol: str) -> type[DifferentialBase]:
    """The `DifferentialBase` subclass of `protocol`, imported on first use.

    Raises:
        UnknownProtocolError: `protocol` is not registered.
        TypeError: the registered class is not a `DifferentialBase` or names another protocol (a registry bug).
    """
    target = _PROTOCOLS.get(protocol)
    if target is None:
        raise UnknownProtocolError(protocol)
    module_name, _, class_name = target.partition(":")
    cls = getattr(importlib.import_module(module_name), class_name)
    if not (isinstance(cls, type) and issubclass(cls, DifferentialBase)):
        msg = f"protocol {protocol!r} is registered as {target}, which is not a DifferentialBase"
        raise TypeError(msg)
    if protocol != cls.PROTOCOL:
        msg = f"protocol {protocol!r} is registered as {target}, whose PROTOCOL is {cls.PROTOCOL!r}"
        raise TypeError(msg)
    return cls


def open_base(protocol: str, port: str, *, mode: BaseMode = "safe", tap: SerialTap | None = None) -> DifferentialBase:
    """A driver of `protocol` for the base on `port`, not woken yet (no I/O happens here).

    Args:
        protocol: a registered protocol name.
        port: device path or URL of the link.
        mode: "safe" keeps the base's reflexes, "full" turns them off.
        tap: sees the raw traffic, for the run log.

    Raises:
        UnknownProtocolError: `protocol` is not registered.
    """
    return base_class(protocol).for_port(port, mode=mode, tap=tap)


def quantize(protocol: str, left_m_s: float, right_m_s: float) -> tuple[float, float]:
    """What a base of `protocol` sends for a command (left, right) [m/s], without a base.

    Raises:
        UnknownProtocolError: `protocol` is not registered.
        ValueError: a speed is not finite.
    """
    return base_class(protocol).quantize(left_m_s, right_m_s)


def wheel_limits(protocol: str) -> WheelLimits:
    """The wheel speed limit and command resolution of a base of `protocol`.

    Raises:
        UnknownProtocolError: `protocol` is not registered.
    """
    return base_class(protocol).wheel_limits()
