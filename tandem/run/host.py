"""The run host: one `tandem run` on either backend, from the router to the exit codes.

This process hosts the Zenoh router and the coordinator; a backend says which child processes make up its
cell (the simulated cell and a daemon per robot, or a daemon per serial port and the tracker bridge) and what
the truth is at the end. Everything else is the same on both, and lives here once:

1. the bus: the router with the run's security (per-run passwords or the cell's certificates), the taps
   (recorder, event tally, live viewers) attached before anything moves;
2. the coordinator, started before the children so no report of theirs is missed;
3. the children, each in a session of its own (a Ctrl-C on the terminal reaches only this process, which
   stops the rest in order), each pointed at its own identity's credentials;
4. the task; on every way out (done, fault, Ctrl-C, SIGTERM) an e-stop goes out so both bases rest at zero;
5. the stop: first the robot daemons (each stops its base), then the cell's infrastructure (the simulated cell,
   the tracker bridge), each group told to stop (SIGTERM), then killed if it lingers;
6. the summary: each robot daemon's exit status by name, the loop's outcome judged against the truth.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from drivers.registry import DEFAULT_PROTOCOL
from logs.recorder import Recorder
from messages.keys import COORDINATOR, CellKeys
from messages.runtime import BaseStatus, EStop, PlannedPush
from messages.scenario import Scenario
from tandem.bus.config_digest import serve_scenario_digest
from tandem.bus.security import CREDENTIALS_ENV, BusSecurity, RunCredentials
from tandem.bus.session import Bus, router
from tandem.cell.coordinator import Coordinator, CoordinatorSettings
from tandem.cell.loop_stats import loop_report
from tandem.task.loop import LoopResult, PrimitiveRecord, Progress, judge
from tandem.task.model import TaskModel
from tandem.task.nominal_plan import nominal_plan

STOP_GRACE_S = 5.0
"""How long a group of children has to end after SIGTERM before it is killed."""


@dataclass
class RunSummary:
    """What `tandem run` prints.

    Attributes:
        success: reached the goal within tolerance, no obstacle contact, no abort.
        outcome: the coordinator's outcome.
        final_error_m, final_error_deg: true final part pose against the goal (sensed on hardware).
        final_part: the final part pose itself (x [m], y [m], θ [rad]; true in simulation, sensed on hardware).
        primitives: primitives executed.
        duration_s: wall time of the task [s].
        sim_time_s: cell-clock time of the task [s].
        obstacle_contact: the part or a robot touched an obstacle or wall (not observed on hardware).
        model_violations: sensed poses outside their predicted boxes.
        log: the run's log file (None until recording lands).
        sim_overruns: control periods the simulated world started more than 0.1 s of wall behind its paced clock
            (each slowed the sim clock down rather than being caught up in a burst).
        sim_slowdowns: episodes of them: the host could not keep `--speed`, the sim clock slowed down.
        sim_speed: the speed the sim clock kept while free to run (sim time over wall time; 0 on hardware).
        sim_command_waits: control periods the simulated world started without a robot's command (it waits for
            each command up to 0.5 s of wall; a dead daemon's are waited for no more).
        contact: who touched an obstacle first, when and where ("" without contact).
        daemons: exit status of each robot daemon this run started, by robot.
        deadman_stops: zero commands each daemon's driver sent because no command came in time (last status).
        control_loop: each daemon's own loop timing (frame received → command written) from its last status.
        events: every event of the cell by kind (filled in by `tandem run`'s tally; empty without one).
        rejected: per process (coordinator, each robot), the messages it refused (malformed, oversized,
            implausible, schedules failing their check); a robot's from its last status.
        preflight: `tandem check`'s verdict before a hardware run (`ok`, `failed`), or that it was skipped.
        dropped: messages the coordinator dropped for what they did, not how they were written, by reason and
            by the process that refused them (`speaks_for_other`: a robot's status naming another robot, under
            that robot; `replayed`: tracker frames or schedules already had, under `tracker` for the coordinator's
            and under each robot for its daemon's; `log_<reason>`: what the run's log did not keep, by the identity
            of its key, `logs.admission`).
        records: the executed primitives (not in the JSON object: `tandem trials --cell runtime` tabulates them).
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
    final_part: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    sim_overruns: int = 0
    sim_slowdowns: int = 0
    sim_speed: float = 0.0
    sim_command_waits: int = 0
    contact: str = ""
    daemons: dict[str, int | None] = field(default_factory=dict)
    deadman_stops: dict[str, int] = field(default_factory=dict)
    control_loop: dict[str, dict[str, float]] = field(default_factory=dict)
    events: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)
    preflight: dict[str, Any] = field(default_factory=dict)
    dropped: dict[str, dict[str, int]] = field(default_factory=dict)
    records: tuple[PrimitiveRecord, ...] = field(default=(), repr=False)

    def to_json(self) -> dict[str, Any]:
        """The `--json` object."""
        return {
            "success": self.success,
            "outcome": self.outcome,
            "final_error": {"position_m": self.final_error_m, "heading_deg": self.final_error_deg},
            "final_part": {"x_m": self.final_part[0], "y_m": self.final_part[1], "theta_rad": self.final_part[2]},
            "primitives": self.primitives,
            "duration_s": self.duration_s,
            "sim_time_s": self.sim_time_s,
            "obstacle_contact": self.obstacle_contact,
            "model_violations": self.model_violations,
            "log": self.log,
            "sim_overruns": self.sim_overruns,
            "sim_slowdowns": self.sim_slowdowns,
            "sim_speed": self.sim_speed,
            "sim_command_waits": self.sim_command_waits,
            "contact": self.contact or None,
            "daemons": self.daemons,
            "deadman_stops": self.deadman_stops,
            "control_loop": self.control_loop,
            "events": self.events,
            "rejected": self.rejected,
            "preflight": self.preflight or None,
            "dropped": self.dropped,
        }


@dataclass(frozen=True)
class BusPlan:
    """How a run's router listens and whom it admits.

    Attributes:
        listen: the router's endpoints.
        router: its security (None: an open bus, `--insecure`).
        credentials: per-run passwords for the processes this run starts, else None (removed when the run ends).
        child_env: the environment of the child this run starts for an identity: how it proves who it is.
        child_secret: what that child reads from the pipe its environment names (its own credentials only), or
            None when the environment says it all (certificates, an open bus).
    """

    listen: tuple[str, ...]
    router: BusSecurity | None
    credentials: RunCredentials | None
    child_env: Callable[[str], dict[str, str]]
    child_secret: Callable[[str], bytes | None] = lambda _identity: None


@dataclass(frozen=True)
class SimClockSummary:
    """How a simulated cell's clock kept the asked speed.

    Attributes:
        slowdowns: episodes the host could not keep `--speed` and the sim clock slowed down.
        command_waits: control periods the world started without a robot's command, after waiting for it.
        speed: the speed the sim clock kept while the coordinator let it run (sim time over wall time).
        held_s: wall time the cell waited for the coordinator (deciding costs no cell time) [s].
    """

    slowdowns: int = 0
    command_waits: int = 0
    speed: float = 0.0
    held_s: float = 0.0


@dataclass(frozen=True)
class Truth:
    """What the cell says happened, once its children have stopped.

    Attributes:
        part: the final part pose (true in simulation, sensed on hardware; NaN when never sensed).
        touched: the part or a robot touched an obstacle (False where not observed).
        overruns: control periods the simulated world fell behind its clock.
        contact: who touched an obstacle first, when and where ("" without contact).
        clock: how the simulated cell's clock kept its pace (None on hardware).
    """

    part: tuple[float, float, float]
    touched: bool = False
    overruns: int = 0
    contact: str = ""
    clock: SimClockSummary | None = None


class Children:
    """The run's child processes by name, each in a session of its own, started with its identity's environment.

    Robot daemons (named by their robot) stop first; the cell's infrastructure (`infrastructure=True`: the
    simulated cell, the tracker bridge) stops after them, so the bases are stopped while the cell still runs.
    """

    def __init__(
        self, env_for: Callable[[str], dict[str, str]], secret_for: Callable[[str], bytes | None] = lambda _i: None
    ) -> None:
        self._env_for = env_for
        self._secret_for = secret_for
        self.processes: dict[str, subprocess.Popen[str]] = {}
        self._infrastructure: list[str] = []

    def start(
        self, name: str, cmd: Sequence[str], identity: str, *, infrastructure: bool = False, pipe_stdout: bool = False
    ) -> subprocess.Popen[str]:
        """Start child `name` (`cmd`) as `identity`; its stdout is a pipe when `pipe_stdout`. A secret for it goes
        through a pipe only it inherits (`CREDENTIALS_ENV` = `fd:N`)."""
        env = self._env_for(identity)
        secret = self._secret_for(identity)
        fds: tuple[int, ...] = ()
        if secret is not None:
            read, write = os.pipe()
            os.write(write, secret)  # a few hundred bytes: the pipe holds them until the child reads
            os.close(write)
            fds = (read,)
            env = {**env, CREDENTIALS_ENV: f"fd:{read}"}
        try:
            proc = subprocess.Popen(
                list(cmd),
                text=True,
                stdout=subprocess.PIPE if pipe_stdout else None,
                start_new_session=True,
                env=env,
                pass_fds=fds,
            )
        finally:
            for fd in fds:
                os.close(fd)
        self.processes[name] = proc
        if infrastructure:
            self._infrastructure.append(name)
        return proc

    def stop(self) -> None:
        """Stop every child: the daemons first, then the infrastructure (SIGTERM, then SIGKILL after a grace)."""
        daemons = [p for n, p in self.processes.items() if n not in self._infrastructure]
        stop_processes(daemons)
        stop_processes([self.processes[n] for n in self._infrastructure])

    def exit_codes(self, names: Sequence[str]) -> dict[str, int | None]:
        """The exit status of each of `names` that was started (None while it runs)."""
        return {n: self.processes[n].returncode for n in names if n in self.processes}


def stop_processes(procs: Sequence[subprocess.Popen[str]], grace_s: float = STOP_GRACE_S) -> None:
    """SIGTERM to every process still running, then wait for all; kill any still alive after `grace_s`."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for p in procs:
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=grace_s)


def child_arguments(scenario_path: Path, overrides: Sequence[str], connect: Sequence[str], cell: str) -> list[str]:
    """What every child of a run is told: the same scenario (file and overrides), the cell, the router."""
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
    tracking_timeout_s: float,
    protocol: str = DEFAULT_PROTOCOL,
    realtime: int = 0,
    log_level: str = "info",
) -> list[str]:
    """The command line of one robot daemon (`realtime`: its SCHED_FIFO priority, 0 for none).

    `tracking_timeout_s` is how long the daemon drives without a tracker frame: the backend's (a simulated
    world that stalls stalls its robots too, so a sim run allows more).
    """
    cmd = [sys.executable, "-m", "tandem.cli", "daemon", *child_arguments(scenario_path, overrides, connect, cell)]
    cmd += ["--robot", robot, "--partner", partner, "--port", port, "--protocol", protocol]
    if realtime:
        cmd += ["--realtime", str(realtime)]
    cmd += ["--log-level", log_level]
    # A simulated base streams on the sim clock: a world stalled by CPU contention stalls its sensors too, so the
    # sensor watchdog gets the tracking timeout's allowance.
    return [*cmd, "--tracking-timeout", str(tracking_timeout_s), "--sensor-timeout", str(max(0.5, tracking_timeout_s))]


@dataclass
class RunningCell:
    """Handles on a running cell (tests inject faults through them).

    Attributes:
        bus: the router session of this process.
        keys: the cell's keys.
        coordinator: the coordinator.
        children: every child process by name (`sim`, each robot id, `tracker`).
        credentials: the run's bus passwords (a test connects as one of the cell's identities), if it has any.
    """

    bus: Bus
    keys: CellKeys
    coordinator: Coordinator
    children: dict[str, subprocess.Popen[str]]
    credentials: RunCredentials | None

    @property
    def sim(self) -> subprocess.Popen[str]:
        """The simulated cell's process (simulated backend only)."""
        return self.children["sim"]

    @property
    def daemons(self) -> dict[str, subprocess.Popen[str]]:
        """Each robot daemon this run started, by robot."""
        return {rid: p for rid, p in self.children.items() if rid in self.coordinator.scenario.robot_ids}


class Backend(Protocol):
    """What differs between the simulated and the hardware cell: its children, its clock and its truth.

    Attributes:
        holds_clock: the coordinator holds the cell's clock (a simulated cell, stepped only within the cell time
            the coordinator grants); False for a real cell, whose clock nobody holds.
    """

    holds_clock: bool

    def start(self, children: Children, connect: Sequence[str]) -> None:
        """Start the cell's processes, connecting them to the router at `connect`; returns once they run."""

    def truth(self, children: Children, result: LoopResult) -> Truth:
        """What the cell says happened (called after every child has stopped)."""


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
    """SIGTERM ends the run like Ctrl-C does (both robots stopped, every child ended)."""

    def handler(_sig: int, _frame: object) -> None:
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


@contextmanager
def hosted_bus(plan: BusPlan) -> Iterator[tuple[Bus, list[str]]]:
    """The router of `plan` with its security, and the endpoints this machine's children connect to (loopback
    when the router also listens there); SIGTERM ends the block as Ctrl-C does, and the plan's per-run
    credentials are deleted however it ends."""
    with (
        credentials_removed(plan.credentials),
        sigterm_as_interrupt(),
        router(plan.listen, security=plan.router) as bus,
    ):
        if plan.credentials is not None:
            plan.credentials.forget_dictionary()
        yield bus, [loc for loc in bus.locators() if "127.0.0.1" in loc] or bus.locators()


@contextmanager
def standing_in_for_the_coordinator(
    scenario: Scenario, keys: CellKeys, plan: BusPlan
) -> Iterator[tuple[Bus, list[str], Children]]:
    """The router of `plan`, serving `scenario`'s digest and the coordinator's liveliness token as a run's
    coordinator does, so daemons started on it wake their bases and take schedules: what `tandem check` and
    `tandem calibrate --skew` need without a task. Yields the bus, the endpoints children connect to, and the
    children (started by the caller once it has subscribed); every child is stopped on the way out."""
    children = Children(plan.child_env, plan.child_secret)
    with hosted_bus(plan) as (bus, connect):
        digest = serve_scenario_digest(bus, keys, scenario)
        bus.declare_token(keys.coordinator_alive)
        try:
            yield bus, connect, children
        finally:
            children.stop()
            digest.stop()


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


def host_run(
    scenario: Scenario,
    model: TaskModel,
    seed: int,
    keys: CellKeys,
    bus_plan: BusPlan,
    backend: Backend,
    *,
    on_ready: Callable[[RunningCell], None] | None = None,
    progress: Callable[[Progress], None] | None = None,
    recorder: Recorder | None = None,
    taps: Sequence[Any] = (),
) -> RunSummary:
    """Run the task once through the whole runtime on `backend`'s cell (the steps of the module docstring).

    Args:
        scenario: the resolved scenario.
        model: the planned path and rotation envelopes.
        seed: seed of the nominal plan (and of the simulated world, which the backend holds).
        keys: the cell's keys.
        bus_plan: the router's endpoints and security, and the children's credentials.
        backend: the cell's processes and its truth.
        on_ready: called with the cell's handles once every process runs.
        progress: the task loop's progress reports (a status line).
        recorder: records everything on the cell's keys (closed by the caller).
        taps: further subscribers attached like the recorder (an event tally, a live viewer).
    """
    wall0 = time.monotonic()
    children = Children(bus_plan.child_env, bus_plan.child_secret)
    with hosted_bus(bus_plan) as (bus, connect):
        for tap in (recorder, *taps):
            if tap is not None:
                tap.attach(bus, keys)
        settings = CoordinatorSettings(holds_clock=backend.holds_clock)
        coordinator = Coordinator(
            scenario, model, bus, keys, settings, pushes=nominal_pushes(scenario, model, seed), progress=progress
        )
        coordinator.start()
        try:
            backend.start(children, connect)
            if on_ready is not None:
                on_ready(RunningCell(bus, keys, coordinator, children.processes, bus_plan.credentials))
            result = run_coordinator(coordinator, bus, keys)
        finally:
            children.stop()
        truth = backend.truth(children, result)
    summary = summarize(
        scenario,
        result,
        truth.part,
        truth.touched,
        time.monotonic() - wall0,
        children.exit_codes(scenario.robot_ids),
        coordinator.last_status,
    )
    summary.rejected = {COORDINATOR: coordinator.rejected(), **summary.rejected}
    summary.dropped = coordinator.dropped()
    replays = {rid: st.replays for rid, st in sorted(coordinator.last_status.items()) if st.replays}
    if replays:
        summary.dropped["replayed"] = {**summary.dropped.get("replayed", {}), **replays}
    if recorder is not None:
        # What the log did not keep (logs.admission), by the identity that sent it.
        summary.dropped.update({f"log_{reason}": by for reason, by in recorder.dropped().items()})
    summary.sim_overruns = truth.overruns
    if truth.clock is not None:
        summary.sim_slowdowns = truth.clock.slowdowns
        summary.sim_speed = truth.clock.speed
        summary.sim_command_waits = truth.clock.command_waits
    summary.contact = truth.contact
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
        final_part=part,
        daemons=codes,
        deadman_stops={rid: st.deadman_stops for rid, st in sorted(statuses.items())},
        control_loop=loop_report(statuses, 1e3 / scenario.control.rate_hz),
        rejected={rid: st.rejected for rid, st in sorted(statuses.items())},
        records=tuple(result.primitives),
    )
