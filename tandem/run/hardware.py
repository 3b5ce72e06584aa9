"""`tandem run --backend hardware`: the task on a real cell, named by the scenario's `[hardware]` section.

This process hosts the Zenoh router (listening where `[hardware].listen` says, so daemons on the robots can
connect) and the coordinator. It starts a robot daemon for every port in `[hardware].ports` (robots whose
daemons run on board are left out and simply connect) and, with `[hardware.tracker]`, the tracker bridge.
There is no ground truth on hardware: the final error is the sensed one and obstacle contact is not observed.
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from logs.recorder import Recorder
from messages.keys import CellKeys
from messages.scenario import HardwareSpec, Scenario
from tandem.bus.certificates import tls_files
from tandem.bus.security import (
    COORDINATOR,
    IDENTITIES,
    KEYS_ENV,
    TRACKER,
    BusSecurity,
    RunCredentials,
    SecurityError,
    cell_access_control,
    check_listen,
    is_loopback,
)
from tandem.bus.session import router
from tandem.cell.coordinator import Coordinator
from tandem.cell.lifetime import child_environment
from tandem.lockstep.simulation import ROBOTS
from tandem.run.sim import (
    RunSummary,
    credentials_removed,
    daemon_command,
    nominal_pushes,
    run_coordinator,
    sigterm_as_interrupt,
    stop_processes,
    summarize,
)
from tandem.task.loop import Progress
from tandem.task.model import TaskModel

HARDWARE_TRACKING_TIMEOUT_S = 0.25


def tracker_command(spec: HardwareSpec, connect: list[str]) -> list[str]:
    """The command line of the tracker bridge."""
    assert spec.tracker is not None
    bodies = ",".join(f"{cell}={name}" for cell, name in spec.tracker.bodies)
    cmd = [sys.executable, "-m", "tandem.cli", "tracker", "--system", spec.tracker.system, "--host", spec.tracker.host]
    cmd += ["--bodies", bodies, "--cell", spec.cell]
    for key, value in spec.tracker.options:
        cmd += ["--option", f"{key}={value}"]
    for endpoint in connect:
        cmd += ["--connect", endpoint]
    return cmd


@dataclass(frozen=True)
class BusPlan:
    """How a hardware run's router listens and whom it admits.

    Attributes:
        listen: the router's endpoints.
        router: its security (None: an open bus, `--insecure`).
        credentials: per-run passwords for the processes this run starts (without `--keys`), else None.
        keys_dir: the cell's certificates (`--keys`), else None.
    """

    listen: tuple[str, ...]
    router: BusSecurity | None
    credentials: RunCredentials | None
    keys_dir: Path | None

    def child_env(self, identity: str) -> dict[str, str]:
        """The environment of the process this run starts for `identity`: how it proves who it is."""
        env = child_environment()
        if self.credentials is not None:
            return self.credentials.child_environment(identity, env)
        if self.keys_dir is not None:
            return {**env, KEYS_ENV: str(self.keys_dir)}
        return env


def bus_plan(listen: Sequence[str], keys: CellKeys, keys_dir: Path | None, insecure: bool) -> BusPlan:
    """The router's endpoints and security for a hardware cell, refusing an open bus on the network.

    With `keys_dir` (`tandem keys`) every process proves its identity with its certificate (mutual TLS): the
    endpoints must be `tls/`, and one on loopback is added for the processes this run starts. Without it, an
    endpoint off loopback is refused unless `insecure`, and the run's own processes get per-run passwords.

    Raises:
        SecurityError: an endpoint the plan cannot secure, or certificate files that cannot be used.
    """
    check_bus_plan(listen, keys_dir, insecure)
    if keys_dir is not None:
        subjects = {identity: {"cert_common_names": [identity]} for identity in IDENTITIES}
        security = BusSecurity(tls=tls_files(keys_dir, COORDINATOR), access_control=cell_access_control(keys, subjects))
        endpoints = tuple(listen) if any(is_loopback(e) for e in listen) else (*listen, "tls/127.0.0.1:0")
        return BusPlan(endpoints, security, None, keys_dir)
    if insecure:
        return BusPlan(tuple(listen), None, None, None)
    credentials = RunCredentials.create()
    return BusPlan(tuple(listen), credentials.router_security(keys), credentials, None)


def check_bus_plan(listen: Sequence[str], keys_dir: Path | None, insecure: bool) -> None:
    """`bus_plan`'s refusals, without making anything (checked before a run plans its task).

    Raises:
        SecurityError: as `bus_plan`.
    """
    if keys_dir is not None:
        if insecure:
            msg = "--keys and --insecure exclude each other"
            raise SecurityError(msg)
        plain = [e for e in listen if not e.startswith("tls/")]
        if plain:
            msg = f"[hardware].listen {plain[0]!r}: with --keys every endpoint must be tls/HOST:PORT"
            raise SecurityError(msg)
        for identity in IDENTITIES:
            tls_files(keys_dir, identity)
        return
    check_listen(listen, False, insecure, "Make the cell's certificates with `tandem keys DIR` and pass --keys DIR")


def run_hardware(
    scenario: Scenario,
    scenario_path: Path,
    overrides: list[str],
    model: TaskModel,
    seed: int,
    on_ready: Callable[[dict[str, Any]], None] | None = None,
    recorder: Recorder | None = None,
    taps: Sequence[Any] = (),
    progress: Callable[[Progress], None] | None = None,
    daemon_log_level: str = "info",
    keys_dir: Path | None = None,
    insecure: bool = False,
) -> RunSummary:
    """Run the task once on the real cell (`progress`, `daemon_log_level`: as `tandem.run.sim.run_sim`'s).

    `keys_dir` (the cell's certificates) and `insecure` (an open bus) are as `bus_plan` takes them.

    Raises:
        ValueError: the scenario has no `[hardware]` section.
        SecurityError: the bus cannot be secured as asked (`bus_plan`).
    """
    hw = scenario.hardware
    if hw is None:
        msg = f"scenario {scenario.name!r} has no [hardware] section (cell, ports, listen, tracker)"
        raise ValueError(msg)
    keys = CellKeys(hw.cell)
    plan = bus_plan(hw.listen, keys, keys_dir, insecure)
    wall0 = time.monotonic()
    procs: list[subprocess.Popen[str]] = []
    with (
        credentials_removed(plan.credentials),
        sigterm_as_interrupt(),
        router(plan.listen, security=plan.router) as bus,
    ):
        local = [loc for loc in bus.locators() if "127.0.0.1" in loc] or bus.locators()
        for tap in (recorder, *taps):
            if tap is not None:
                tap.attach(bus, keys)
        coordinator = Coordinator(
            scenario, model, bus, keys, pushes=nominal_pushes(scenario, model, seed), progress=progress
        )
        coordinator.start()
        partners = dict(zip(ROBOTS, reversed(ROBOTS), strict=True))
        try:
            for rid, port in hw.ports:
                cmd = daemon_command(
                    scenario_path,
                    overrides,
                    rid,
                    partners[rid],
                    port,
                    local,
                    hw.cell,
                    HARDWARE_TRACKING_TIMEOUT_S,
                    hw.protocol,
                    hw.realtime,
                    daemon_log_level,
                )
                procs.append(subprocess.Popen(cmd, text=True, start_new_session=True, env=plan.child_env(rid)))
            if hw.tracker is not None:
                procs.append(
                    subprocess.Popen(
                        tracker_command(hw, local), text=True, start_new_session=True, env=plan.child_env(TRACKER)
                    )
                )
            if on_ready is not None:
                on_ready({"bus": bus, "keys": keys, "coordinator": coordinator, "processes": procs})
            result = run_coordinator(coordinator, bus, keys)
        finally:
            stop_processes(procs)
    codes = {rid: p.returncode for (rid, _), p in zip(hw.ports, procs, strict=False)}
    sensed = result.sensed_final
    nan = float("nan")
    part = sensed if sensed is not None else (nan, nan, nan)
    out = summarize(scenario, result, part, False, time.monotonic() - wall0, codes, coordinator.last_status)
    out.rejected = {COORDINATOR: coordinator.rejected(), **out.rejected}
    out.log = None if recorder is None else str(recorder.path)
    return out
