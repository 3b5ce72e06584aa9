"""One configuration everywhere, on real Zenoh sessions (loopback, scouting off): the coordinator serves its
scenario digest; a robot daemon on the same scenario accepts schedules, one on another scenario refuses them,
reports why and ends; a daemon or sim cell process on another scenario exits with an error naming both digests.
"""

from __future__ import annotations

import contextlib
import dataclasses
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from drivers.create2.driver import Create2Driver
from messages.control import Event, Schedule, Segment, SegmentKind, WheelCommand
from messages.freshness import new_session
from messages.keys import CellKeys
from messages.runtime import BaseState
from messages.scenario import Scenario
from messages.scenario_digest import SHORT, ScenarioDigest, scenario_digest
from messages.stop_reason import StopReason
from messages.tracker import BodyPose, TrackerFrame
from sim_backend.create2_emulator import Create2Emulator
from tandem.bus.config_digest import DigestCheck, DigestState, serve_scenario_digest
from tandem.bus.session import Bus, client
from tandem.cell.daemon import DaemonSettings, RobotDaemon
from tandem.config.scenario_file import load_scenario
from tandem.run.host import daemon_command
from tandem.run.sim import SIM_TRACKING_TIMEOUT_S, sim_cell_command
from tests.integration.waiting import wait_for

pytestmark = pytest.mark.timeout(60)

REPO = Path(__file__).resolve().parents[2]
TINY = REPO / "tests" / "data" / "tiny_task.toml"
OTHER = ("control.gain_per_s=3.0",)  # same file and name, one override apart: another cell
KEYS = CellKeys("digest")
DRIVE_DIRECT = 145
LONG_S = 30.0  # a re-publication period longer than any test: only the first publication and queries count
# 0.3 m along +x at 0.1 m/s from (1, 1), starting 0.2 s into the cell clock.
LINE = Schedule(
    "r1",
    "x+",
    0.3,
    200_000_000,
    (Segment(SegmentKind.LINE, 0.0, 3.5, 1.0, 1.0, length_m=0.3, speed_m_s=0.1, accel_m_s2=0.2),),
)


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario(TINY)


@pytest.fixture(scope="module")
def other() -> Scenario:
    return load_scenario(TINY, OTHER)


class Coordinator:
    """The coordinator's side of the cell, as far as these tests need it: what it sees on the bus."""

    def __init__(self, hub: Bus) -> None:
        self.hub = hub
        self.lock = threading.Lock()
        self.events: list[Event] = []
        self.commands: list[WheelCommand] = []
        self.alive: set[str] = set()
        hub.subscribe(KEYS.events, Event, lambda _k, e: self._on_event(e))
        hub.subscribe(KEYS.robot("r1", "cmd"), WheelCommand, lambda _k, c: self._on_command(c))
        hub.watch_liveliness(f"{KEYS.root}/robot/*/alive", self._on_token)

    def _on_event(self, event: Event) -> None:
        with self.lock:
            self.events.append(event)

    def _on_command(self, command: WheelCommand) -> None:
        with self.lock:
            self.commands.append(command)

    def _on_token(self, key: str, alive: bool) -> None:
        with self.lock:
            (self.alive.add if alive else self.alive.discard)(key.split("/")[-2])

    def kinds(self) -> list[str]:
        with self.lock:
            return [e.kind for e in self.events]


@pytest.fixture
def cell(hub: Bus) -> Coordinator:
    return Coordinator(hub)


@pytest.fixture
def base() -> Iterator[tuple[Create2Emulator, Create2Driver]]:
    with Create2Emulator() as emu, Create2Driver(emu.port) as drv:
        yield emu, drv


def start_daemon(hub: Bus, scenario: Scenario, driver: Create2Driver, fatal: list[str]) -> tuple[RobotDaemon, Bus]:
    bus = client(hub.locators())
    daemon = RobotDaemon(
        scenario, "r1", "r2", driver, bus, KEYS, DaemonSettings(tracking_timeout_s=10.0), on_fatal=fatal.append
    )
    daemon.start()
    return daemon, bus


@contextlib.contextmanager
def served_daemon(
    hub: Bus, served: Scenario, own: Scenario, driver: Create2Driver
) -> Iterator[tuple[RobotDaemon, list[str]]]:
    """The coordinator's digest of `served` on the bus and a daemon on `own`; yields it and its fatal reasons."""
    server = serve_scenario_digest(hub, KEYS, served, period_s=LONG_S)
    fatal: list[str] = []
    daemon, bus = start_daemon(hub, own, driver, fatal)
    try:
        yield daemon, fatal
    finally:
        daemon.close()
        bus.close()
        server.stop()


def offer_schedule(hub: Bus, daemon: RobotDaemon, cell: Coordinator) -> None:
    """Publish the schedule until the daemon decided on it (subscriptions reach the router asynchronously)."""

    def decided() -> bool:
        hub.publish(KEYS.robot("r1", "schedule"), LINE)
        return daemon.controller.schedule is not None or "schedule_rejected" in cell.kinds()

    assert wait_for(decided, timeout=5.0, step=0.05)


def stream_frames(hub: Bus, until: object, n: int = 400) -> None:
    """Frames of r1 resting at the schedule's start, 10 ms apart on the cell clock, until `until()` holds."""
    for seq in range(n):
        hub.publish(KEYS.tracker_frame, TrackerFrame(seq * 10_000_000, seq, (BodyPose("r1", 1.0, 1.0, 0.0),)))
        if callable(until) and until():
            return
        threading.Event().wait(0.003)


def test_a_daemon_started_after_the_coordinator_gets_the_digest_by_query_and_accepts_schedules(
    hub: Bus, cell: Coordinator, scenario: Scenario, base: tuple[Create2Emulator, Create2Driver]
) -> None:
    emu, driver = base
    with served_daemon(hub, scenario, scenario, driver) as (daemon, fatal):
        # The token goes up only once the digest matched: the coordinator starts nothing before that.
        assert wait_for(lambda: "r1" in cell.alive, timeout=5.0)
        assert daemon.digest.state is DigestState.CONFIRMED
        assert daemon.state is BaseState.IDLE
        offer_schedule(hub, daemon, cell)
        assert daemon.controller.schedule == LINE
        assert "schedule_rejected" not in cell.kinds()

        def moving() -> bool:
            with cell.lock:
                return any(c.tick and c.left_m_s > 0.05 for c in cell.commands)

        stream_frames(hub, moving)
        assert moving(), "the accepted schedule drives the base"
        assert wait_for(lambda: emu.wheel_speeds_mm_s[0] > 50)
        assert fatal == []


def test_a_daemon_on_another_scenario_refuses_schedules_reports_both_digests_and_ends(
    hub: Bus,
    cell: Coordinator,
    scenario: Scenario,
    other: Scenario,
    base: tuple[Create2Emulator, Create2Driver],
) -> None:
    emu, driver = base
    with served_daemon(hub, scenario, other, driver) as (daemon, fatal):
        assert wait_for(lambda: bool(fatal), timeout=5.0)
        ours, theirs = scenario_digest(scenario), scenario_digest(other)
        assert ours != theirs
        assert fatal == [
            f"scenario digest mismatch: coordinator has {ours[:SHORT]} (assembly_tiny), this daemon r1 has"
            f" {theirs[:SHORT]} (assembly_tiny): run every process of a cell with the same scenario file and --set"
            " overrides"
        ]
        assert wait_for(lambda: "scenario_mismatch" in cell.kinds())
        with cell.lock:
            reported = next(e for e in cell.events if e.kind == "scenario_mismatch")
        assert (reported.source, reported.detail) == ("daemon.r1", fatal[0])
        assert (daemon.state, daemon.reason) == (BaseState.STOPPED, fatal[0])
        offer_schedule(hub, daemon, cell)
        assert daemon.controller.schedule is None
        stream_frames(hub, None, n=60)
        assert wait_for(lambda: len(cell.commands) >= 10)
        with cell.lock:
            assert all((c.left_m_s, c.right_m_s) == (0.0, 0.0) for c in cell.commands)
            assert {c.reason for c in cell.commands if c.tick} == {fatal[0]}
        assert emu.wheel_speeds_mm_s == (0, 0)
        assert "r1" not in cell.alive, "a daemon on another scenario never joins the cell"


def test_a_daemon_started_before_the_coordinator_waits_stopped_then_joins_on_the_periodic_digest(
    hub: Bus, cell: Coordinator, scenario: Scenario, base: tuple[Create2Emulator, Create2Driver]
) -> None:
    _emu, driver = base
    fatal: list[str] = []
    daemon, bus = start_daemon(hub, scenario, driver, fatal)
    server = None
    try:
        assert wait_for(lambda: daemon.state is BaseState.STARTING)
        assert daemon.reason == "waiting for the coordinator's scenario digest on tandem/digest/scenario"
        offer_schedule(hub, daemon, cell)
        assert daemon.controller.schedule is None, "no schedule before the digest"
        assert "r1" not in cell.alive
        server = serve_scenario_digest(hub, KEYS, scenario, period_s=0.2)
        assert wait_for(lambda: "r1" in cell.alive, timeout=5.0)
        assert daemon.state is BaseState.IDLE
        assert fatal == []
    finally:
        daemon.close()
        bus.close()
        if server is not None:
            server.stop()


def test_a_digest_check_confirms_once_and_a_mismatch_is_final(scenario: Scenario, other: Scenario) -> None:
    check = DigestCheck(scenario, "sim cell")
    same = ScenarioDigest(1, "coordinator", scenario.name, scenario_digest(scenario))
    different = ScenarioDigest(2, "coordinator", other.name, scenario_digest(other))
    assert check.wait(0.0) is DigestState.PENDING
    assert check.offer(same) is DigestState.CONFIRMED
    assert check.offer(same) is None
    assert check.offer(different) is DigestState.MISMATCH
    assert check.offer(same) is None
    assert check.state is DigestState.MISMATCH
    assert "this sim cell has" in check.mismatch


def test_the_digest_ignores_where_the_scenario_was_loaded_from(scenario: Scenario, tmp_path: Path) -> None:
    copy = tmp_path / "copy.toml"
    copy.write_text(f'extends = "{TINY}"\n')
    again = load_scenario(copy)
    assert again.source != scenario.source
    assert scenario_digest(again) == scenario_digest(scenario)


@pytest.mark.parametrize("process", ["daemon", "sim-cell"])
def test_a_process_on_another_scenario_exits_with_both_digests(
    process: str, hub: Bus, cell: Coordinator, scenario: Scenario, other: Scenario
) -> None:
    server = serve_scenario_digest(hub, KEYS, scenario, period_s=LONG_S)
    with Create2Emulator() as emu:
        if process == "daemon":
            cmd = daemon_command(TINY, OTHER, "r1", "r2", emu.port, hub.locators(), KEYS.cell, SIM_TRACKING_TIMEOUT_S)
        else:
            cmd = sim_cell_command(TINY, OTHER, 0, 1.0, hub.locators(), KEYS.cell)
        try:
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=45, check=False, cwd=REPO)
        finally:
            server.stop()
        drives = [bytes(data) for op, data in emu.received if op == DRIVE_DIRECT]
        assert all(d == bytes(4) for d in drives), "the base was only ever told zero"
        assert emu.wheel_speeds_mm_s == (0, 0)
    assert done.returncode == 2, done.stderr
    who = "daemon r1" if process == "daemon" else "sim cell"
    assert (
        f"scenario digest mismatch: coordinator has {scenario_digest(scenario)[:SHORT]} (assembly_tiny), this {who}"
        f" has {scenario_digest(other)[:SHORT]} (assembly_tiny)"
    ) in done.stderr
    assert done.stdout == "", "a sim cell on another scenario never offers its ports"
    assert wait_for(lambda: "scenario_mismatch" in cell.kinds())
    assert "r1" not in cell.alive


def test_a_malformed_schedule_is_refused_on_arrival_and_the_base_stays_at_rest(
    hub: Bus, cell: Coordinator, scenario: Scenario, base: tuple[Create2Emulator, Create2Driver]
) -> None:
    # An arc of radius 0 threw on every control tick for seconds before the check on arrival.
    bad = Schedule("r1", "theta+", 0.3, 200_000_000, (Segment(SegmentKind.ARC, 0.0, 3.0, 1.0, 1.0, length_m=0.3),))
    emu, driver = base
    with served_daemon(hub, scenario, scenario, driver) as (daemon, fatal):
        assert wait_for(lambda: "r1" in cell.alive, timeout=5.0)

        def refused() -> bool:
            hub.publish(KEYS.robot("r1", "schedule"), bad)
            return "schedule_rejected" in cell.kinds()

        assert wait_for(refused, timeout=5.0, step=0.05)
        with cell.lock:
            why = [e.detail for e in cell.events if e.kind == "schedule_rejected"]
        assert "segment 0 (arc): radius_m 0.0: an arc needs a radius" in why[0]
        assert daemon.controller.schedule is None
        stream_frames(hub, None, n=50)
        assert emu.wheel_speeds_mm_s == (0, 0)
        assert daemon.tick_faults == 0
        assert fatal == []


def test_a_base_that_goes_silent_with_its_port_open_is_a_fault_within_half_a_second(
    hub: Bus, cell: Coordinator, scenario: Scenario, base: tuple[Create2Emulator, Create2Driver]
) -> None:
    """A base switched off (or dropped to Passive) while its serial port stays open sends no sensor frames:
    after 0.5 s the daemon stops it, latched, reports a fault and publishes its stop (the coordinator then
    stops the cell as a team, as for any stopped robot)."""
    emu, driver = base
    with served_daemon(hub, scenario, scenario, driver) as (daemon, _fatal):
        assert wait_for(lambda: driver.frames > 20, timeout=5.0)  # streaming, as a live base does
        assert _state(daemon) is not BaseState.STOPPED
        emu.power_off()
        off = time.monotonic()
        assert wait_for(lambda: daemon.reason == StopReason.BASE_SILENT, timeout=3.0, step=0.01)
        took = time.monotonic() - off
        print(f"base silent -> daemon fault after {took * 1e3:.0f} ms")
        assert 0.45 < took < 0.5 + 0.4  # the timeout, plus room for the watchdog's period and a host stall
        assert _state(daemon) is BaseState.STOPPED
        assert daemon.controller.latched_reason == StopReason.BASE_SILENT
        assert wait_for(lambda: "fault" in cell.kinds(), timeout=2.0)
        faults = [e.detail for e in cell.events if e.kind == "fault"]
        assert "no sensor frame from the base" in faults[0]


def test_a_control_tick_that_raises_stops_the_base_and_reports_once_then_counts(
    hub: Bus,
    cell: Coordinator,
    scenario: Scenario,
    base: tuple[Create2Emulator, Create2Driver],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A fault inside a tick (a bug, a value the check did not foresee) must not repeat silently on every frame:
    the base is stopped, the schedule dropped, one `fault` event says why, later ones are numbered."""
    emu, driver = base
    with served_daemon(hub, scenario, scenario, driver) as (daemon, fatal):
        assert wait_for(lambda: "r1" in cell.alive, timeout=5.0)
        offer_schedule(hub, daemon, cell)
        assert daemon.controller.schedule is not None

        def broken(*_a: object, **_k: object) -> None:
            raise ZeroDivisionError("float division by zero")

        monkeypatch.setattr(daemon.controller, "tick", broken)
        stream_frames(hub, lambda: daemon.tick_faults >= 3, n=400)
        assert daemon.tick_faults >= 3
        assert _schedule(daemon) is None
        assert _state(daemon) is BaseState.STOPPED
        assert emu.wheel_speeds_mm_s == (0, 0)
        assert wait_for(lambda: cell.kinds().count("fault") >= 2, timeout=2.0)
        with cell.lock:
            faults = [e.detail for e in cell.events if e.kind == "fault"]
        assert "control tick failed (ZeroDivisionError: float division by zero)" in faults[0]
        assert "(fault 2)" in faults[1]
        assert fatal == []


# Read through functions: mypy would otherwise keep the narrowing of an earlier assert on the same attribute.
def _state(daemon: RobotDaemon) -> BaseState:
    return daemon.state


def _schedule(daemon: RobotDaemon) -> Schedule | None:
    return daemon.controller.schedule


def test_replayed_and_duplicated_frames_and_schedules_are_refused_and_counted(
    hub: Bus, cell: Coordinator, scenario: Scenario, base: tuple[Create2Emulator, Create2Driver]
) -> None:
    """Issue 25, freshness: frames re-published on the tracker's key (its own session, or an earlier run's)
    and a schedule sent twice change nothing; a tracker that restarted (a new session) is followed."""
    _emu, driver = base
    decimation = round(scenario.tracker.rate_hz / scenario.control.rate_hz)

    def frames(session: int, seqs: range) -> None:
        for seq in seqs:
            body = (BodyPose("r1", 1.0, 1.0, 0.0),)
            hub.publish(KEYS.tracker_frame, TrackerFrame(seq * 10_000_000, seq, body, session=session))
            threading.Event().wait(0.002)

    with served_daemon(hub, scenario, scenario, driver) as (daemon, _fatal):
        assert wait_for(lambda: "r1" in cell.alive, timeout=5.0)
        first = new_session()
        frames(first, range(1, 61))
        ticks = 60 // decimation  # one on each frame numbered a multiple of the decimation
        assert wait_for(lambda: daemon.loop.ticks == ticks), daemon.loop.ticks
        frames(first, range(1, 61))  # the same frames again: a replay on the tracker's own session
        assert wait_for(lambda: daemon.replays >= 60)
        assert daemon.loop.ticks == ticks, "a replayed frame ticked the control"
        assert daemon.frame_freshness.refused == {"duplicate": 60}
        restarted = new_session()
        frames(restarted, range(1, 31))  # the tracker restarted: followed from its first frame
        assert wait_for(lambda: daemon.loop.ticks == ticks + 30 // decimation), daemon.loop.ticks
        frames(first, range(61, 71))  # the earlier run's frames, numbered on: a session already left
        assert wait_for(lambda: daemon.frame_freshness.refused["old_session"] == 10)
        assert daemon.frame_freshness.restarted == 1

        numbered = dataclasses.replace(LINE, session=new_session(), seq=1)

        def offer() -> bool:
            hub.publish(KEYS.robot("r1", "schedule"), numbered)
            return daemon.controller.schedule == numbered

        assert wait_for(offer, timeout=5.0, step=0.05)
        before = daemon.schedule_freshness.total_refused()
        offer()
        assert wait_for(lambda: daemon.schedule_freshness.total_refused() >= before + 1)
        assert daemon.schedule_freshness.refused.keys() == {"duplicate"}
        assert "schedule_rejected" not in cell.kinds()  # the coordinator counts those as answers: none for replays
