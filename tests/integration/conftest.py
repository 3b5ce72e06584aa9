"""Fixtures shared by the integration tests: one recorded run of the whole runtime, made once per session."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from messages.control import Event
from messages.scenario import Scenario
from messages.tracker import BodyPose, TrackerFrame
from tandem.bus.security import BusSecurity
from tandem.bus.session import Bus, client, router
from tandem.run.host import RunningCell, RunSummary
from tandem.run.log import open_recorder
from tandem.run.sim import run_sim
from tandem.task.model import TaskModel
from tests.integration.waiting import wait_for

REPO = Path(__file__).resolve().parents[2]
TINY = REPO / "tests" / "data" / "tiny_task.toml"
CELL = "logs"


@pytest.fixture
def hub() -> Iterator[Bus]:
    """A router session on loopback (any free port, scouting off), closed after the test."""
    bus = router()
    try:
        yield bus
    finally:
        bus.close()


JUNK_FRAMES = (b"{not json", b"[" * 5000, b'{"type": "TrackerFrame", "version": 1}')
"""What the recorded run gets on its tracker-frame key early on; the last names its type (so the log files it
with the frames) but is no valid frame."""


FLOOD = 100
"""Large, well-formed messages an authenticated insider sends the recorded run, of each kind (issue 25)."""


def flood(cell: RunningCell) -> None:
    """As `operator`, events of 64 KiB (an event's cap is 8 KiB); as `sim`, tracker frames of 2 000 bodies
    (a frame's is 16 KiB): what grew the log without bound and starved the daemons into dead-man stops."""
    assert cell.credentials is not None
    big_event = Event(0, "operator", "note", "x" * 64 * 1024)
    bodies = tuple(BodyPose(f"b{k}", 0.0, 0.0, 0.0) for k in range(2000))
    big_frame = TrackerFrame(0, 10**9, bodies)
    with (
        client(cell.bus.locators(), BusSecurity(credentials=cell.credentials.credentials("operator"))) as op,
        client(cell.bus.locators(), BusSecurity(credentials=cell.credentials.credentials("sim"))) as sim,
    ):
        for _ in range(FLOOD):
            op.publish(cell.keys.events_from("operator"), big_event)
            sim.publish(cell.keys.tracker_frame, big_frame)
            time.sleep(0.01)
        time.sleep(0.5)  # the last ones reach the router before the sessions close


@pytest.fixture(scope="session")
def recorded(
    tmp_path_factory: pytest.TempPathFactory, tiny_task: tuple[Scenario, TaskModel]
) -> tuple[RunSummary, Path]:
    """The tiny task run in the sim backend at 16x (held: only the wall time changes), recorded (cell `logs`)."""
    scenario, model = tiny_task
    path = tmp_path_factory.mktemp("run") / "tiny.mcap"
    recorder = open_recorder(path, scenario, 0, "sim", 16.0, ["test"])
    summary = None

    def junk(cell: RunningCell) -> None:
        # Malformed tracker frames from a peer: every subscriber of frames refuses and counts them, the log
        # keeps them as they came, and every reader of the log must step over them. Sent once both daemons
        # report (their subscriptions are up by then), from a thread: the run goes on meanwhile.
        def send() -> None:
            if wait_for(lambda: {"r1", "r2"} <= set(cell.coordinator.last_status), timeout=60.0, step=0.05):
                for payload in JUNK_FRAMES:
                    cell.bus.publish_raw(cell.keys.tracker_frame, payload)
                flood(cell)

        threading.Thread(target=send, daemon=True).start()

    try:
        summary = run_sim(scenario, TINY, [], model, 0, 16.0, CELL, on_ready=junk, recorder=recorder)
    finally:
        recorder.close(None if summary is None else summary.to_json())
    return summary, path
