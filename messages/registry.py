"""Every bus message type by name: what the recorder, replay and inspection decode by a payload's `type`."""

from __future__ import annotations

from typing import Any

from messages.control import Event, Schedule, WheelCommand
from messages.runtime import (
    BaseStatus,
    ClockEcho,
    ClockProbe,
    ContactForces,
    Estimate,
    EStop,
    Liveliness,
    Plan,
    SerialTraffic,
)
from messages.scenario_digest import ScenarioDigest
from messages.tracker import TrackerFrame

_ALL = (
    TrackerFrame,
    Schedule,
    WheelCommand,
    Event,
    Estimate,
    BaseStatus,
    EStop,
    Plan,
    Liveliness,
    SerialTraffic,
    ContactForces,
    ScenarioDigest,
    ClockProbe,
    ClockEcho,
)
MESSAGE_TYPES: dict[str, type[Any]] = {cls.__name__: cls for cls in _ALL}
