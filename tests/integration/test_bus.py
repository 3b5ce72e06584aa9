"""The Zenoh bus on loopback: a router and clients, typed messages, rejected garbage, liveliness."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time
from collections.abc import Callable

import pytest

from messages.control import WheelCommand
from messages.keys import CellKeys
from messages.tracker import BodyPose, TrackerFrame
from tandem.bus.session import Bus, BusConfig, client
from tests.integration.waiting import wait_for

KEYS = CellKeys("test")


def test_the_router_listens_on_loopback_only(hub: Bus) -> None:
    locators = hub.locators()
    assert locators
    assert all(loc.startswith("tcp/127.0.0.1:") for loc in locators)
    assert all(not loc.endswith(":0") for loc in locators)


def _rejected_between_good_frames(hub: Bus, send_bad: Callable[[Bus], None]) -> dict[str, int]:
    """A client's decoder counts after `send_bad(hub)` went out between two good frames, once the second of
    them arrived (so the subscriber is still alive and in order)."""
    got: list[TrackerFrame] = []
    with client(hub.locators()) as c:
        decoder = c.subscribe(KEYS.tracker_frame, TrackerFrame, lambda _k, m: got.append(m))
        frame = TrackerFrame(5, 1, (BodyPose("part", 1.0, 2.0, 0.1),))

        # Subscriptions propagate to the router asynchronously: publish until the first one lands.
        def publish_and_check() -> bool:
            hub.publish(KEYS.tracker_frame, frame)
            return bool(got)

        assert wait_for(publish_and_check)
        send_bad(hub)
        last = TrackerFrame(6, 99, frame.bodies)
        hub.publish(KEYS.tracker_frame, last)
        assert wait_for(lambda: bool(got) and got[-1] == last)
        return dict(decoder.rejected)


def test_a_client_receives_typed_messages_and_counts_garbage(hub: Bus) -> None:
    def garbage(bus: Bus) -> None:
        bus.publish_raw(KEYS.tracker_frame, b'{"type":"TrackerFrame","version":1,"t_ns":1,"seq":1,"bodies":[NaN]}')
        bus.publish_raw(KEYS.tracker_frame, b"\x00garbage")
        bus.publish(KEYS.tracker_frame, WheelCommand("r1", 0, 0.0, 0.0))  # a valid message of the wrong type

    assert _rejected_between_good_frames(hub, garbage) == {"json": 2, "type": 1}


def test_deep_nesting_and_oversized_payloads_never_escape_a_subscriber(hub: Bus) -> None:
    from messages.codec import MAX_MESSAGE_BYTES

    def hostile(bus: Bus) -> None:
        bus.publish_raw(KEYS.tracker_frame, b"[" * 10_000)  # a RecursionError in json, before this release
        bus.publish_raw(KEYS.tracker_frame, b" " * (MAX_MESSAGE_BYTES + 1))
        bus.publish_raw(KEYS.tracker_frame, b"[" * 100_000)  # over a frame's own 16 KiB cap: refused unread

    assert _rejected_between_good_frames(hub, hostile) == {"json": 1, "size": 2}


def test_a_killed_process_liveliness_token_vanishes_fast(hub: Bus) -> None:
    code = (
        "import sys, time; from tandem.bus.session import client; c = client(sys.argv[1:]); "
        "c.declare_token('tandem/test/robot/r9/alive'); print('up', flush=True); time.sleep(60)"
    )
    seen: list[tuple[bool, float]] = []
    lock = threading.Lock()

    def on_alive(_key: str, alive: bool) -> None:
        with lock:
            seen.append((alive, time.monotonic()))

    hub.watch_liveliness(KEYS.robot("r9", "alive"), on_alive)
    proc = subprocess.Popen([sys.executable, "-c", code, *hub.locators()], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "up"
        assert wait_for(lambda: any(a for a, _ in seen), timeout=10.0)
        killed = time.monotonic()
        proc.kill()
        assert wait_for(lambda: any(not a for a, _ in seen), timeout=5.0)
        gone = next(t for a, t in seen if not a)
        assert gone - killed < 0.3
    finally:
        proc.kill()
        proc.wait(timeout=5)


def test_the_tracker_bridge_publishes_mock_bodies_projected_to_the_plane(hub: Bus) -> None:
    got: list[TrackerFrame] = []
    hub.subscribe(KEYS.tracker_frame, TrackerFrame, lambda _k, m: got.append(m))
    # r1 is turned 90° about z (qw = qz = √½); r2 is named but absent from the system.
    mock = "lshape(1.5,2.5,0.1,1,0,0,0);robot1(0.5,0.25,0,0.7071068,0,0,0.7071068)"
    cmd = [sys.executable, "-m", "tandem.cli", "tracker", "--system", "mock", "--option", f"rigid_bodies={mock}"]
    cmd += ["--bodies", "part=lshape,r1=robot1,r2=robot2", "--cell", "test", "--frames", "300", "--json"]
    cmd += [f"--connect={loc}" for loc in hub.locators()]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=False)
    assert done.returncode == 0, done.stderr
    assert "r2 ('robot2') not in the frame" in done.stderr
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    assert summary["frames"] == 300
    assert summary["missing"] == {"part": 0, "r1": 0, "r2": 300}
    assert wait_for(lambda: len(got) > 100)
    frame = got[-1]
    assert frame.get("r2") is None
    part, r1 = frame.get("part"), frame.get("r1")
    assert part is not None
    assert r1 is not None
    assert (part.x_m, part.y_m, part.theta_rad) == pytest.approx((1.5, 2.5, 0.0), abs=1e-6)
    assert (r1.x_m, r1.y_m, r1.theta_rad) == pytest.approx((0.5, 0.25, math.pi / 2), abs=1e-6)


def test_a_flood_of_valid_messages_from_one_identity_is_cut_to_its_rate_before_decoding(hub: Bus) -> None:
    """Issue 25: 30 000 well-formed events from one key as fast as it can send them; the subscriber takes its burst
    and rate (`messages.limits`: 10 000, then 5 000 a second) and counts the rest, while another key's events
    all come through."""
    from messages.control import Event
    from messages.limits import max_rate

    rate, burst = max_rate("Event")
    got: dict[str, int] = {}
    decoder = hub.subscribe(KEYS.events, Event, lambda k, _e: got.__setitem__(k, got.get(k, 0) + 1))
    flooder, other = KEYS.events_from("operator"), KEYS.events_from("r1")
    # A blocking publisher: under congestion Zenoh would drop puts on the way, and all 30 000 must arrive.
    with Bus(BusConfig(mode="client", connect=tuple(hub.locators()), block=True)) as bus:
        time.sleep(0.3)  # the subscription reaches the client
        started = time.monotonic()
        event = Event(0, "operator", "note", "x")
        for _ in range(30_000):
            bus.publish(flooder, event)
        for _ in range(10):
            bus.publish(other, Event(0, "r1", "note", "y"))
        elapsed = time.monotonic() - started
        assert wait_for(lambda: got.get(other) == 10, timeout=10.0)
        assert wait_for(lambda: got.get(flooder, 0) + decoder.rejected["rate"] >= 30_000, timeout=10.0)
    assert got[flooder] <= burst + rate * (elapsed + 1.0)
    assert decoder.rejected["rate"] == 30_000 - got[flooder] > 0
    assert hub.gates[-1].limited == {flooder: decoder.rejected["rate"]}
