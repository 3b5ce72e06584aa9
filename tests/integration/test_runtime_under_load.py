"""A simulated run's outcome does not depend on how busy its host is (issue 22 §3).

The same run of the whole runtime (router, coordinator, two daemons on ptys, the sim cell) twice: once as the
host is, once with more busy processes than it has cores. The simulated cell never runs ahead of the control it
simulates (each period waits for both robots' commands, the coordinator holds its clock while it decides), so
the loaded run's clock only runs slower: it must end with the same part pose, to the bit in practice; the test
allows 1 mm and 0.1°.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from messages.scenario import Scenario
from tandem.config.scenario_file import load_scenario
from tandem.run.host import RunSummary
from tandem.run.sim import run_sim
from tandem.task.model import TaskModel

REPO = Path(__file__).resolve().parents[2]
TINY = REPO / "tests" / "data" / "tiny_task.toml"
# Two primitives of the tiny task: about 40 s of cell time, 2 s of wall at 20x on an idle host.
OVERRIDES = ["tracking.max_primitives=2"]
SPEED = 20.0
BUSY = max(6, 3 * (os.cpu_count() or 2))
"""Busy processes of the loaded run: three per core, at least six (what the issue measured under)."""

POSITION_TOL_M = 1e-3
HEADING_TOL_RAD = math.radians(0.1)


@contextmanager
def busy_host(n: int) -> Iterator[None]:
    """`n` processes spinning on the CPU for the block's duration, stopped however it ends."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait(timeout=10)


def test_a_loaded_host_slows_the_sim_clock_and_changes_nothing_else(tiny_task: tuple[Scenario, TaskModel]) -> None:
    scenario = load_scenario(TINY, OVERRIDES)
    model = tiny_task[1]  # the primitive limit changes no plan

    def run(cell: str) -> RunSummary:
        return run_sim(scenario, TINY, OVERRIDES, model, 0, SPEED, cell, daemon_log_level="warning")

    calm = run("calm")
    with busy_host(BUSY):
        loaded = run("loaded")
    print(f"calm: {calm.to_json()}\nloaded with {BUSY} busy processes: {loaded.to_json()}")
    for summary in (calm, loaded):
        assert summary.primitives == 2, summary.outcome
        assert summary.daemons == {"r1": 0, "r2": 0}
        assert summary.sim_command_waits == 0, "a period started without a robot's command"
        assert summary.deadman_stops == {"r1": 0, "r2": 0}
    assert loaded.sim_time_s == calm.sim_time_s
    dx = loaded.final_part[0] - calm.final_part[0]
    dy = loaded.final_part[1] - calm.final_part[1]
    assert math.hypot(dx, dy) <= POSITION_TOL_M, (calm.final_part, loaded.final_part)
    assert abs(math.remainder(loaded.final_part[2] - calm.final_part[2], math.tau)) <= HEADING_TOL_RAD
    assert loaded.outcome == calm.outcome
    assert loaded.obstacle_contact == calm.obstacle_contact
