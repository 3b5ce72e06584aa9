"""`tandem run` in the simulated backend: every process of a real cell, on loopback.

The run host (`tandem.run.host`) hosts the Zenoh router and the coordinator; this backend starts the simulated
cell (world, tracker, one emulated Create 2 per robot on a pseudo-terminal) and one robot daemon per robot
(`tandem daemon`), connected to the router as a client and to its emulated base through the real serial
driver. The simulated cell's last line of output is the truth: the part's true final pose and any contact.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from logs.recorder import Recorder
from messages.keys import SIM, CellKeys, partner_of
from messages.scenario import Scenario
from tandem.bus.security import RunCredentials, cell_identities
from tandem.bus.session import LOOPBACK_ANY_PORT
from tandem.cell.lifetime import child_environment
from tandem.run.host import (
    BusPlan,
    Children,
    RunningCell,
    RunSummary,
    SimClockSummary,
    Truth,
    child_arguments,
    daemon_command,
    host_run,
)
from tandem.run.preflight import PreflightSettings, check_cell
from tandem.run.preflight_checks import CheckResult
from tandem.task.loop import LoopResult, Progress
from tandem.task.model import TaskModel

# A simulated world that stalls (CPU contention) stalls its robots too, so a gap in wall time is no hazard
# there; a hardware daemon keeps the 0.25 s default.
SIM_TRACKING_TIMEOUT_S = 1.0


def sim_cell_command(
    scenario_path: Path,
    overrides: Sequence[str],
    seed: int,
    speed: float,
    connect: Sequence[str],
    cell: str,
    run: int = 0,
    *,
    held: bool = True,
    faults: Sequence[str] = (),
) -> list[str]:
    """The command line of the simulated cell (`run`: its world seeded as that run of the lockstep trials).

    `held`: the run's coordinator grants the cell its time, so deciding costs none (tandem.cell.sim_cell); a cell
    nobody decides in (`tandem check`) runs on by itself. `faults`: `tandem sim-cell`'s `--hide`/`--switch-off`.
    """
    cmd = [sys.executable, "-m", "tandem.cli", "sim-cell", *child_arguments(scenario_path, overrides, connect, cell)]
    cmd += ["--seed", str(seed), "--run-index", str(run), "--speed", repr(speed), *faults]
    return [*cmd, "--held"] if held else cmd


def _last_json(text: str) -> dict[str, Any]:
    for line in reversed(text.strip().splitlines()):
        if line.startswith("{"):
            out: dict[str, Any] = json.loads(line)
            return out
    msg = "the simulated cell printed no result"
    raise RuntimeError(msg)


class SimBackend:
    """The simulated cell: `tandem sim-cell` and one `tandem daemon` per robot, on this machine.

    Its clock is held by the coordinator (`holds_clock`) in a run: the cell steps only within the time granted.
    For `tandem check` (`held=False`) it runs on by itself, broken as `faults` say (`tandem sim-cell`'s flags).
    """

    def __init__(
        self,
        scenario: Scenario,
        scenario_path: Path,
        overrides: Sequence[str],
        seed: int,
        speed: float,
        cell: str,
        daemon_log_level: str,
        run: int = 0,
        *,
        held: bool = True,
        faults: Sequence[str] = (),
    ) -> None:
        self.holds_clock = held
        self.faults = tuple(faults)
        self.run = run
        self.scenario = scenario
        self.scenario_path = scenario_path
        self.overrides = overrides
        self.seed = seed
        self.speed = speed
        self.cell = cell
        self.daemon_log_level = daemon_log_level

    def start(self, children: Children, connect: Sequence[str]) -> None:
        """The simulated cell first (it makes the bases' ports), then a daemon per robot on its base's port."""
        cmd = sim_cell_command(
            self.scenario_path,
            self.overrides,
            self.seed,
            self.speed,
            connect,
            self.cell,
            self.run,
            held=self.holds_clock,
            faults=self.faults,
        )
        sim = children.start("sim", cmd, SIM, infrastructure=True, pipe_stdout=True)
        assert sim.stdout is not None
        first = sim.stdout.readline()
        if not first.startswith("{"):
            msg = f"the simulated cell did not start (exit {sim.wait(timeout=10)})"
            raise RuntimeError(msg)
        started = json.loads(first)
        ports: dict[str, str] = started["ports"]
        offsets: dict[str, float] = started.get("clock_offsets_s", {})
        robots = self.scenario.robot_ids
        for rid in robots:
            cmd = daemon_command(
                self.scenario_path,
                self.overrides,
                rid,
                partner_of(robots, rid),
                ports[rid],
                connect,
                self.cell,
                SIM_TRACKING_TIMEOUT_S,
                log_level=self.daemon_log_level,
            )
            # The host clock the cell drew for this robot's daemon (only `tandem check` reads it).
            children.start(rid, [*cmd, "--clock-offset", repr(float(offsets.get(rid, 0.0)))], rid)

    def truth(self, children: Children, result: LoopResult) -> Truth:
        """The simulated cell's last line: the part's true final pose, obstacle contact, overruns."""
        sim = children.processes["sim"]
        assert sim.stdout is not None
        out = _last_json(sim.stdout.read())
        part = out["part"]
        return Truth(
            (float(part[0]), float(part[1]), float(part[2])),
            bool(out["obstacle_contact"]),
            int(out["overruns"]),
            str(out.get("contact", "")),
            SimClockSummary(
                int(out.get("slowdowns", 0)),
                int(out.get("command_waits", 0)),
                float(out.get("speed", 0.0)),
                float(out.get("held_s", 0.0)),
            ),
        )


def sim_bus_plan(scenario: Scenario, keys: CellKeys) -> BusPlan:
    """A simulated cell's bus: on loopback, with fresh passwords for this run's processes only; the router admits
    nobody else, and each identity may publish only its own keys (tandem.bus.security)."""
    credentials = RunCredentials.create(cell_identities(scenario.robot_ids))
    return BusPlan(
        (LOOPBACK_ANY_PORT,),
        credentials.router_security(keys),
        credentials,
        lambda _identity: child_environment(),
        credentials.secret_for,
    )


def check_sim(
    scenario: Scenario,
    scenario_path: Path,
    overrides: Sequence[str],
    seed: int,
    settings: PreflightSettings,
    cell: str = "sim",
    faults: Sequence[str] = (),
    daemon_log_level: str = "warning",
    progress: Callable[[int, int], None] | None = None,
) -> list[CheckResult]:
    """`tandem check` on the simulated cell (world seeded by `seed`; `faults`: `tandem sim-cell`'s
    `--hide`/`--switch-off`), running on by itself at real-time speed."""
    keys = CellKeys(cell)
    backend = SimBackend(
        scenario, scenario_path, overrides, seed, 1.0, cell, daemon_log_level, held=False, faults=faults
    )
    limits = replace(settings.limits, tracking_timeout_s=SIM_TRACKING_TIMEOUT_S)
    plan = sim_bus_plan(scenario, keys)
    return check_cell(scenario, keys, plan, backend, replace(settings, limits=limits), progress=progress)


def run_sim(
    scenario: Scenario,
    scenario_path: Path,
    overrides: Sequence[str],
    model: TaskModel,
    seed: int,
    speed: float,
    cell: str = "sim",
    on_ready: Callable[[RunningCell], None] | None = None,
    progress: Callable[[Progress], None] | None = None,
    recorder: Recorder | None = None,
    taps: Sequence[Any] = (),
    daemon_log_level: str = "info",
    run: int = 0,
) -> RunSummary:
    """Run the task once through the whole runtime in the simulated backend.

    Args:
        scenario: the resolved scenario.
        scenario_path, overrides: how the other processes load the same scenario.
        model: the planned path and rotation envelopes.
        seed: seed of the simulated world.
        speed: sim clock rate against real time.
        cell: cell name (key prefix `tandem/<cell>/`).
        on_ready: called with the cell's handles once every process runs.
        recorder: records everything on the cell's keys (closed by the caller).
        progress: the task loop's progress reports (a status line).
        daemon_log_level: what the daemons log to the shared stderr (`tandem run` without `-v`: warning).
        run: run index under `seed`: the world is seeded as that run of the lockstep trials (`tandem trials`).
    """
    assert scenario.task is not None
    keys = CellKeys(cell)
    plan = sim_bus_plan(scenario, keys)
    backend = SimBackend(scenario, scenario_path, overrides, seed, speed, cell, daemon_log_level, run)
    return host_run(
        scenario,
        model,
        seed,
        keys,
        plan,
        backend,
        on_ready=on_ready,
        progress=progress,
        recorder=recorder,
        taps=taps,
    )
