"""The base protocol registry and the contract every registered `DifferentialBase` keeps, without hardware."""

from __future__ import annotations

import math

import pytest

from drivers.base import BACKOFF_INITIAL_S, BACKOFF_MAX_S, BaseCounters, DifferentialBase, LinkState, ReconnectBackoff
from drivers.create2.driver import Create2Driver
from drivers.errors import NotConnectedError
from drivers.registry import (
    DEFAULT_PROTOCOL,
    UnknownProtocolError,
    base_class,
    open_base,
    protocol_names,
    quantize,
    wheel_limits,
)
from geometry.units import NS

PROTOCOLS = protocol_names()


def test_the_registry_names_the_create2_as_default() -> None:
    assert DEFAULT_PROTOCOL in PROTOCOLS
    assert base_class("create2") is Create2Driver


def test_an_unknown_protocol_is_refused_with_the_known_names() -> None:
    with pytest.raises(UnknownProtocolError, match=r"unknown base protocol 'roomba9000'; choose from: create2"):
        base_class("roomba9000")
    with pytest.raises(UnknownProtocolError):
        open_base("roomba9000", "/dev/null")


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_each_registered_base_instantiates_closed_with_zero_counters(protocol: str) -> None:
    cls = base_class(protocol)
    assert protocol == cls.PROTOCOL
    seen: list[tuple[str, bytes]] = []
    base = open_base(protocol, "/dev/tandem-no-such-port", tap=lambda d, b: seen.append((d, b)))
    assert isinstance(base, cls)
    assert isinstance(base, DifferentialBase)
    assert base.state is LinkState.CLOSED
    assert not base.connected
    assert base.counters == BaseCounters()
    assert (base.frames, base.checksum_errors) == (0, 0)
    assert seen == [], "no I/O before wake()"


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_each_registered_base_refuses_commands_until_woken(protocol: str) -> None:
    base = open_base(protocol, "/dev/tandem-no-such-port")
    with pytest.raises(NotConnectedError):
        base.drive(0.1, 0.1)
    with pytest.raises(NotConnectedError):
        base.reconnect(0)  # closed on purpose: wake() first, not reconnect()
    with pytest.raises(ValueError, match="finite"):
        base.drive(math.nan, 0.0)
    base.stop()  # never raises without a link
    base.service(NS)
    assert base.poll() == []
    base.close()
    base.close()  # idempotent


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_each_registered_base_exposes_positive_limits(protocol: str) -> None:
    limits = wheel_limits(protocol)
    assert 0.0 < limits.resolution_m_s < limits.max_speed_m_s < 10.0


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_each_registered_base_quantises_to_its_resolution_within_its_limit(protocol: str) -> None:
    limits = wheel_limits(protocol)
    vmax, step = limits.max_speed_m_s, limits.resolution_m_s
    assert quantize(protocol, 0.0, -0.0) == (0.0, 0.0)
    assert quantize(protocol, 3.0 * vmax, -3.0 * vmax) == (vmax, -vmax)
    for v in (0.0123, -0.2871, 0.5 * vmax, vmax - step / 4):
        left, right = quantize(protocol, v, -v)
        assert abs(left - v) <= step / 2 + 1e-12
        assert right == -left
        assert abs(left / step - round(left / step)) < 1e-9, "a multiple of the resolution"
        assert quantize(protocol, left, right) == (left, right), "idempotent: a sent command sends the same"
    with pytest.raises(ValueError, match="finite"):
        quantize(protocol, math.inf, 0.0)


def test_the_create2_rounds_to_mm_s_and_clamps_to_500() -> None:
    assert wheel_limits("create2").max_speed_m_s == 0.5
    assert wheel_limits("create2").resolution_m_s == 0.001
    assert Create2Driver.quantize(0.1234, -0.7) == (0.123, -0.5)
    assert Create2Driver.quantize(0.0005, -0.0015) == (0.0, -0.002)  # Python rounds halves to even
    assert Create2Driver.quantize(0.4996, 0.25) == (0.5, 0.25)


def test_the_backoff_waits_0_1_s_doubling_to_2_s_and_starts_over_after_a_reset() -> None:
    backoff = ReconnectBackoff()
    assert (backoff.initial_s, backoff.max_s) == (BACKOFF_INITIAL_S, BACKOFF_MAX_S) == (0.1, 2.0)
    assert backoff.due(0)
    waits = []
    now = 0
    for _ in range(7):
        assert backoff.due(now)
        waits.append(backoff.failed(now))
        assert not backoff.due(now)
        assert backoff.next_attempt_ns is not None
        assert not backoff.due(backoff.next_attempt_ns - 1)
        now = backoff.next_attempt_ns
    assert waits == [0.1, 0.2, 0.4, 0.8, 1.6, 2.0, 2.0]
    backoff.allow_now()  # a new port: at once, without forgetting the wait
    assert backoff.due(now - 1)
    assert backoff.failed(now) == 2.0
    backoff.reset()
    assert backoff.due(0)
    assert backoff.failed(0) == 0.1


def test_a_backoff_must_start_above_zero_and_below_its_cap() -> None:
    with pytest.raises(ValueError, match="0 < initial_s <= max_s"):
        ReconnectBackoff(0.0, 1.0)
    with pytest.raises(ValueError, match="0 < initial_s <= max_s"):
        ReconnectBackoff(3.0, 2.0)
