"""Stop reasons: the strings on the wire are unchanged, and each recorded text is read back as its reason."""

from __future__ import annotations

import pytest

from messages.codec import decode, encode
from messages.control import WheelCommand
from messages.stop_reason import StopReason, estop_reason


@pytest.mark.parametrize(
    ("reason", "text"),
    [
        (StopReason.NONE, ""),
        (StopReason.STALE_TRACKING, "stale tracking"),
        (StopReason.NON_FINITE_COMMAND, "non-finite command"),
        (StopReason.COORDINATOR_LOST, "coordinator lost"),
        (StopReason.PARTNER_LOST, "partner robot lost during a primitive"),
        (StopReason.SERIAL_PORT_LOST, "serial port lost"),
    ],
)
def test_each_reason_is_the_text_every_log_holds(reason: StopReason, text: str) -> None:
    assert reason == text
    assert StopReason.of(text) is reason
    wire = encode(WheelCommand("r1", 1, 0.0, 0.0, True, 3, -1, reason))
    assert f'"reason":"{text}"' in wire.decode()
    assert StopReason.of(decode(WheelCommand, wire).reason) is reason


def test_an_estop_keeps_its_source_and_reason_and_reads_back_as_an_estop() -> None:
    text = estop_reason("cli", "operator")
    assert text == "e-stop from cli: operator"
    assert StopReason.of(text) is StopReason.ESTOP
    assert StopReason.of("scenario digest mismatch: coordinator has 3fa2 (a), this daemon r1 has 91bc (a)") is (
        StopReason.SCENARIO_MISMATCH
    )


def test_a_text_no_version_sent_is_no_reason() -> None:
    assert StopReason.of("e-stopped") is None
    assert StopReason.of("stale tracking!") is None
    assert StopReason.of(" leading space") is None


def test_who_decides_each_reason() -> None:
    internal = {r for r in StopReason if r.internal}
    latched = {r for r in StopReason if r.latched}
    assert internal == {StopReason.NONE, StopReason.STALE_TRACKING, StopReason.NON_FINITE_COMMAND}
    assert latched == {
        StopReason.ESTOP,
        StopReason.COORDINATOR_LOST,
        StopReason.SCENARIO_MISMATCH,
        StopReason.BASE_SILENT,
    }
    # The team stop is neither: external, but it ends with the schedule.
    assert not StopReason.PARTNER_LOST.internal
    assert not StopReason.PARTNER_LOST.latched
