"""`tandem run` in the simulated backend: every process of a real cell, on loopback.

This process hosts the Zenoh router, the coordinator and the simulated cell (world, tracker, one emulated
Create 2 per robot on a pseudo-terminal). Each robot daemon is its own process (`tandem daemon`), connected to
the router as a client and to its emulated base through the real serial driver. On any exit path (success,
fault, Ctrl-C, SIGTERM) both daemons are told to stop, then terminated, then killed if they linger.
"""

from __future__ import annotations

import json
import logging
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers.registry import DEFAULT_PROTOCOL
from logs.recorder import Recorder
from messages.keys import CellKeys
from messages.runtime import BaseStatus, EStop, PlannedPush
from messages.scenario import Scenario
from tandem.bus.security import COORDINATOR, SIM, RunCredentials
from tandem.bus.session import Bus, router
from tandem.cell.coordinator import Coordinator
from tandem.cell.lifetime import child_environment
from tandem.cell.loop_stats import loop_report
from tandem.lockstep.simulation import ROBOTS
from tandem.task.loop import LoopResult, Progress, judge
from tandem.task.model import TaskModel
from tandem.task.nominal_plan import nominal_plan

_log = logging.getLogger(__name__)

# A simulated world that stalls (CPU contention) stalls its robots too, so a gap in wall time is no hazard
# there; a hardware daemon keeps the 0.25 s default.
SIM_TRACKING_TIMEOUT_S = 1.0


@dataclass
class RunSummary:
    """What `tandem run` prints.

    Attributes:
        success: reached the goal within tolerance, no obstacle contact, no abort.
        outcome: the coordinator's outcome.
        final_error_m, final_error_deg: true final part pose against the goal.
        primitives: primitives executed.
        duration_s: wall time of the task [s].
        sim_time_s: cell-clock time of the task [s].
        obstacle_contact: the part or a robot touched an obstacle or wall.
        model_violations: sensed poses outside their predicted boxes.
        log: the run's log file (None until recording lands).
        sim_overruns: control periods the simulated world fell more than 0.1 s behind its clock.
        contact: who touched an obstacle first, when and where ("" without contact).
        daemons: exit status of each daemon process.
        deadman_stops: zero commands each daemon's driver sent because no command came in time (last status).
        control_loop: each daemon's own loop timing (frame received → command written) from its last status.
        events: every event of the cell by kind (filled in by `tandem run`'s tally; empty without one).
        rejected: per process (coordinator, r1, r2), the messages it refused (malformed, oversized, implausible,
            schedules failing their check); a robot's from its last status.
    """

    success: bool
    outcome: str
    final_error_m: float
    final_error_deg: float
    primitives: int
    duration_s: float
    sim_time_s: float
    obstacle_contact: bool
    model_violations: int
    log: str | None = None
    sim_overruns: int = 0
    contact: str = ""
    daemons: dict[str, int | None] = field(default_factory=dict)
    deadman_stops: dict[str, int] = field(default_factory=dict)
    control_loop: dict[str, dict[str, float]] = field(default_factory=dict)
    events: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The `--json` object."""
        return {
            "success": self.success,
            "outcome": self.outcome,
            "final_error": {"position_m": self.final_error_m, "heading_deg": self.final_error_deg},
            "primitives": self.primitives,
            "duration_s": self.duration_s,
            "sim_time_s": self.sim_time_s,
            "obstacle_contact": self.obstacle_contact,
            "model_violations": self.model_violations,
            "log": self.log,
            "sim_overruns": self.sim_overruns,
            "contact": self.contact or None,
            "daemons": self.daemons,
            "deadman_stops": self.deadman_stops,
            "control_loop": self.control_loop,
            "events": self.events,
            "rejected": self.rejected,
        }


def _common(scenario_path: Path, overrides: Sequence[str], connect: Sequence[str], cell: str) -> list[str]:
    cmd = [str(scenario_path), "--cell", cell]
    for endpoint in connect:
        cmd += ["--connect", endpoint]
    for o in overrides:
        cmd += ["--set", o]
    return cmd


def daemon_command(
    scenario_path: Path,
    overrides: Sequence[str],
    robot: str,
    partner: str,
    port: str,
    connect: Sequence[str],
    cell: str,
    tracking_timeout_s: float = SIM_TRACKING_TIMEOUT_S,
    protocol: str = DEFAULT_PROTOCOL,
    realtime: int = 0,
    log_level: str = "info",
) -> list[str]:
    """The command line of one robot daemon (`realtime`: its SCHED_FIFO priority, 0 for none)."""
    cmd = [sys.executable, "-m", "tandem.cli", "daemon", *_common(scenario_path, overrides, connect, cell)]
    cmd += ["--robot", robot, "--partner", partner, "--port", port, "--protocol", protocol]
    if realtime:
        cmd += ["--realtime", str(realtime)]
    cmd += ["--log-level", log_level]
    # A simulated base streams on the sim clock: a world stalled by CPU contention stalls its sensors too, so the
    # sensor watchdog gets the tracking timeout's allowance.
    return [*cmd, "--tracking-timeout", str(tracking_timeout_s), "--sensor-timeout", str(max(0.5, tracking_timeout_s))]


def sim_cell_command(
    scenario_path: Path, overrides: Sequence[str], seed: int, speed: float, connect: Sequence[str], cell: str
) -> list[str]:
    """The command line of the simulated cell."""
    cmd = [sys.executable, "-m", "tandem.cli", "sim-cell", *_common(scenario_path, overrides, connect, cell)]
    return [*cmd, "--seed", str(seed), "--speed", repr(speed)]


def stop_processes(procs: Sequence[subprocess.Popen[str]]) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + 5.0
    for p in procs:
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=5.0)


def _last_json(text: str) -> dict[str, Any]:
    for line in reversed(text.strip().splitlines()):
        if line.startswith("{"):
            out: dict[str, Any] = json.loads(line)
            return out
    msg = "the simulated cell printed no result"
    raise RuntimeError(msg)


@contextmanager
def credentials_removed(credentials: RunCredentials | None) -> Iterator[None]:
    """Delete `credentials`' files however the block ends (nothing to do for None: a run without them)."""
    try:
        yield
    finally:
        if credentials is not None:
            credentials.remove()


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    def handler(_sig: int, _frame: object) -> None:
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def nominal_pushes(scenario: Scenario, model: TaskModel, seed: int) -> tuple[PlannedPush, ...]:
    """The nominal primitive plan the coordinator publishes (a dry run of the tracker along the path)."""
    steps = nominal_plan(scenario, model, seed).steps
    return tuple(PlannedPush(st.action.primitive, st.action.distance_m, st.action.start) for st in steps)


def run_coordinator(coordinator: Coordinator, bus: Bus, keys: CellKeys) -> LoopResult:
    """Run the task; on every way out (done, fault, Ctrl-C) an e-stop goes out so both bases rest at zero."""
    try:
        result = coordinator.run()
    except KeyboardInterrupt:
        bus.publish(keys.estop_from(COORDINATOR), EStop(max(coordinator.now(), 0), COORDINATOR, "interrupted"))
        raise
    # Both robots stop before the daemons go: the last command a base kept is zero.
    bus.publish(keys.estop_from(COORDINATOR), EStop(max(coordinator.now(), 0), COORDINATOR, "task over"))
    time.sleep(0.2)
    return result


@dataclass
class RunningCell:
    """Handles on the running cell's processes (tests inject faults through them).

    Attributes:
        bus: the router session of this process.
        keys: the cell's keys.
        coordinator: the coordinator.
        sim: the simulated cell's process.
        daemons: each robot daemon's process.
        credentials: the run's bus credentials (a test connects as one of the cell's identities with them).
    """

    bus: Bus
    keys: CellKeys
    coordinator: Coordinator
    sim: subprocess.Popen[str]
    daemons: dict[str, subprocess.Popen[str]]
    credentials: RunCredentials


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
    """
    assert scenario.task is not None
    keys = CellKeys(cell)
    wall0 = time.monotonic()
    procs: list[subprocess.Popen[str]] = []
    # Fresh passwords for this run's processes only; the router admits nobody else, and each identity may
    # publish only its own keys (tandem.bus.security).
    credentials = RunCredentials.create()
    with (
        credentials_removed(credentials),
        sigterm_as_interrupt(),
        router(security=credentials.router_security(keys)) as bus,
    ):
        endpoints = bus.locators()
        for tap in (recorder, *taps):
            if tap is not None:
                tap.attach(bus, keys)
        coordinator = Coordinator(
            scenario, model, bus, keys, pushes=nominal_pushes(scenario, model, seed), progress=progress
        )
        coordinator.start()
        try:
            # Own sessions (process groups): a Ctrl-C on the terminal reaches only us; we stop the rest in order.
            sim = subprocess.Popen(
                sim_cell_command(scenario_path, overrides, seed, speed, endpoints, cell),
                stdout=subprocess.PIPE,
                text=True,
                start_new_session=True,
                env=credentials.child_environment(SIM, child_environment()),
            )
            procs.append(sim)
            assert sim.stdout is not None
            first = sim.stdout.readline()
            if not first.startswith("{"):
                msg = f"the simulated cell did not start (exit {sim.wait(timeout=10)})"
                raise RuntimeError(msg)
            ports: dict[str, str] = json.loads(first)["ports"]
            partners = dict(zip(ROBOTS, reversed(ROBOTS), strict=True))
            daemons = {
                rid: subprocess.Popen(
                    daemon_command(
                        scenario_path,
                        overrides,
                        rid,
                        partners[rid],
                        ports[rid],
                        endpoints,
                        cell,
                        log_level=daemon_log_level,
                    ),
                    text=True,
                    start_new_session=True,
                    env=credentials.child_environment(rid, child_environment()),
                )
                for rid in ROBOTS
            }
            procs.extend(daemons.values())
            if on_ready is not None:
                on_ready(RunningCell(bus, keys, coordinator, sim, daemons, credentials))
            result = run_coordinator(coordinator, bus, keys)
        finally:
            stop_processes(procs[1:])
            stop_processes(procs[:1])
        codes = {rid: p.returncode for rid, p in daemons.items()}
        truth = _last_json(sim.stdout.read())
    summary = summarize(
        scenario,
        result,
        tuple(truth["part"]),
        bool(truth["obstacle_contact"]),
        time.monotonic() - wall0,
        codes,
        coordinator.last_status,
    )
    summary.rejected = {COORDINATOR: coordinator.rejected(), **summary.rejected}
    summary.sim_overruns = int(truth["overruns"])
    summary.contact = str(truth.get("contact", ""))
    summary.log = None if recorder is None else str(recorder.path)
    return summary


def summarize(
    scenario: Scenario,
    result: LoopResult,
    part: tuple[float, float, float],
    touched: bool,
    wall_s: float,
    codes: dict[str, int | None],
    statuses: Mapping[str, BaseStatus],
) -> RunSummary:
    """The run's summary: the loop's outcome judged by the final pose (`part`, true or sensed)."""
    assert scenario.task is not None
    verdict = judge(scenario.task, result.outcome, part, touched)
    return RunSummary(
        success=verdict.success,
        outcome=verdict.outcome,
        final_error_m=verdict.final_error_m,
        final_error_deg=verdict.final_error_deg,
        primitives=len(result.primitives),
        duration_s=wall_s,
        sim_time_s=result.cell_time_s,
        obstacle_contact=touched,
        model_violations=result.model_violations,
        daemons=codes,
        deadman_stops={rid: st.deadman_stops for rid, st in sorted(statuses.items())},
        control_loop=loop_report(statuses, 1e3 / scenario.control.rate_hz),
        rejected={rid: st.rejected for rid, st in sorted(statuses.items())},
    )
