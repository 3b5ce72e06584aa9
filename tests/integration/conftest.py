"""Fixtures shared by the integration tests: one recorded run of the whole runtime, made once per session."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from tandem.bus.session import Bus, router
from tandem.config.scenario_file import load_scenario
from tandem.run.host import RunningCell, RunSummary
from tandem.run.log import open_recorder
from tandem.run.sim import run_sim
from tandem.task.model import prepare_task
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


@pytest.fixture(scope="session")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[RunSummary, Path]:
    """The tiny task run in the sim backend at 8x, recorded (cell `logs`): ~15 s, shared by the log tests."""
    scenario = load_scenario(TINY)
    model = prepare_task(scenario, 0)
    path = tmp_path_factory.mktemp("run") / "tiny.mcap"
    recorder = open_recorder(path, scenario, 0, "sim", 8.0, ["test"])
    summary = None

    def junk(cell: RunningCell) -> None:
        # Malformed tracker frames from a peer: every subscriber of frames refuses and counts them, the log
        # keeps them as they came, and every reader of the log must step over them. Sent once both daemons
        # report (their subscriptions are up by then), from a thread: the run goes on meanwhile.
        def send() -> None:
            if wait_for(lambda: {"r1", "r2"} <= set(cell.coordinator.last_status), timeout=60.0, step=0.05):
                for payload in JUNK_FRAMES:
                    cell.bus.publish_raw(cell.keys.tracker_frame, payload)

        threading.Thread(target=send, daemon=True).start()

    try:
        summary = run_sim(scenario, TINY, [], model, 0, 8.0, CELL, on_ready=junk, recorder=recorder)
    finally:
        recorder.close(None if summary is None else summary.to_json())
    return summary, path
