"""Why a base is stopped: the `reason` of a `WheelCommand` and of a `BaseStatus`.

The values are the strings the runtime has always sent, so the wire format and old logs decode unchanged.
Two reasons carry a detail after their value: an e-stop (`e-stop from <source>: <reason>`) and a scenario
mismatch (`scenario digest mismatch: <both digests>`); `StopReason.of` recognises those too.

Who decides each reason matters to replay, which re-executes the controller on recorded inputs:
- `internal`: the controller decides it from its own inputs (pose estimate, schedule, time), so replay
  recomputes it;
- `latched`: it came from outside and holds until the task is reset; replay re-applies it, latched;
- `PARTNER_LOST` (team stop): it came from outside (the partner's liveliness) and holds until the next
  schedule; replay re-applies it for each tick that recorded it.
"""

from __future__ import annotations

from enum import StrEnum


class StopReason(StrEnum):
    """A stop reason; the value is its text on the wire."""

    NONE = ""  # following, or idle
    STALE_TRACKING = "stale tracking"
    NON_FINITE_COMMAND = "non-finite command"
    ESTOP = "e-stop"  # sent as "e-stop from <source>: <reason>" (see `estop_reason`)
    COORDINATOR_LOST = "coordinator lost"
    PARTNER_LOST = "partner robot lost during a primitive"
    SCENARIO_MISMATCH = "scenario digest mismatch"  # sent with both digests after a colon
    SERIAL_PORT_LOST = "serial port lost"  # the daemon's status only: no command reaches the base then
    BASE_SILENT = "base sensors silent"  # the port is open but no sensor frame came (powered off, Passive)

    @property
    def internal(self) -> bool:
        """The controller decides this stop from its own inputs (replay recomputes it)."""
        return self in _INTERNAL

    @property
    def latched(self) -> bool:
        """The stop came from outside and holds until the task is reset (replay re-applies it, latched)."""
        return self in _LATCHED

    @classmethod
    def of(cls, text: str) -> StopReason | None:
        """The reason a recorded text is, with or without its detail; None for a text no version sent.

        Examples: "stale tracking" -> STALE_TRACKING, "e-stop from cli: operator" -> ESTOP, "" -> NONE.
        """
        try:
            return cls(text)
        except ValueError:
            pass
        for reason in _WITH_DETAIL:
            if text.startswith((f"{reason.value} ", f"{reason.value}:")):
                return reason
        return None


_INTERNAL = frozenset({StopReason.NONE, StopReason.STALE_TRACKING, StopReason.NON_FINITE_COMMAND})
_LATCHED = frozenset(
    {StopReason.ESTOP, StopReason.COORDINATOR_LOST, StopReason.SCENARIO_MISMATCH, StopReason.BASE_SILENT}
)
_WITH_DETAIL = (StopReason.ESTOP, StopReason.SCENARIO_MISMATCH)


def estop_reason(source: str, reason: str) -> str:
    """The stop text of an e-stop: `e-stop from <source>: <reason>` (what every log since v1 holds)."""
    return f"{StopReason.ESTOP.value} from {source}: {reason}"
