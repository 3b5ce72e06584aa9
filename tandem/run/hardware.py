"""`tandem run --backend hardware`: the task on a real cell, named by the scenario's `[hardware]` section.

The run host (`tandem.run.host`) hosts the Zenoh router (listening where `[hardware].listen` says, so daemons
on the robots can connect) and the coordinator. This backend starts a robot daemon for every port in
`[hardware].ports` (robots whose daemons run on board are left out and simply connect) and, with
`[hardware.tracker]`, the tracker bridge. There is no ground truth on hardware: the final error is the sensed
one and obstacle contact is not observed.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from logs.recorder import Recorder
from messages.keys import COORDINATOR, TRACKER, CellKeys, partner_of
from messages.scenario import HardwareSpec, Scenario
from tandem.bus.certificates import tls_files
from tandem.bus.security import (
    KEYS_ENV,
    BusSecurity,
    RunCredentials,
    SecurityError,
    cell_access_control,
    cell_identities,
    check_listen,
    is_loopback,
)
from tandem.cell.lifetime import child_environment
from tandem.run.host import BusPlan, Children, RunningCell, RunSummary, Truth, daemon_command, host_run
from tandem.run.preflight import PreflightSettings, check_cell
from tandem.run.preflight_checks import CheckResult
from tandem.task.loop import LoopResult, Progress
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


def local_identities(spec: HardwareSpec) -> list[str]:
    """The identities whose processes this machine runs for a hardware cell: the coordinator, a daemon per port of
    `[hardware].ports`, the tracker bridge of `[hardware.tracker]`. Only theirs are its private keys to hold."""
    return [COORDINATOR, *(rid for rid, _port in spec.ports), *([TRACKER] if spec.tracker is not None else [])]


def bus_plan(
    listen: Sequence[str],
    keys: CellKeys,
    keys_dir: Path | None,
    insecure: bool,
    identities: Sequence[str],
    local: Sequence[str] | None = None,
) -> BusPlan:
    """The router's endpoints and security for a hardware cell, refusing an open bus on the network.

    With `keys_dir` (`tandem keys`) every process proves its identity with its certificate (mutual TLS): the
    endpoints must be `tls/`, and one on loopback is added for the processes this run starts. Without it, an
    endpoint off loopback is refused unless `insecure`, and the run's own processes get per-run passwords.
    `identities` are every identity of the cell (the router admits each by its certificate's name); `local` those
    whose processes this machine runs (all of them by default), whose key files must be here.

    Raises:
        SecurityError: an endpoint the plan cannot secure, or certificate files that cannot be used.
    """
    check_bus_plan(listen, keys_dir, insecure, identities if local is None else local)
    if keys_dir is not None:
        subjects = {identity: {"cert_common_names": [identity]} for identity in identities}
        security = BusSecurity(tls=tls_files(keys_dir, COORDINATOR), access_control=cell_access_control(keys, subjects))
        endpoints = tuple(listen) if any(is_loopback(e) for e in listen) else (*listen, "tls/127.0.0.1:0")
        certificates = str(keys_dir)
        return BusPlan(endpoints, security, None, lambda _identity: {**child_environment(), KEYS_ENV: certificates})
    if insecure:
        return BusPlan(tuple(listen), None, None, lambda _identity: child_environment())
    credentials = RunCredentials.create(identities)
    return BusPlan(
        tuple(listen),
        credentials.router_security(keys),
        credentials,
        lambda _identity: child_environment(),
        credentials.secret_for,
    )


def check_bus_plan(listen: Sequence[str], keys_dir: Path | None, insecure: bool, identities: Sequence[str]) -> None:
    """`bus_plan`'s refusals, without making anything (checked before a run plans its task); `identities` are
    those whose certificate and key files must be in `keys_dir` (this machine's, `local_identities`).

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
        for identity in identities:
            tls_files(keys_dir, identity)
        return
    check_listen(listen, False, insecure, "Make the cell's certificates with `tandem keys DIR` and pass --keys DIR")


class HardwareBackend:
    """The real cell's processes on this machine: a daemon per serial port, the tracker bridge."""

    holds_clock = False  # the tracker's clock runs on its own

    def __init__(
        self, scenario: Scenario, scenario_path: Path, overrides: Sequence[str], daemon_log_level: str
    ) -> None:
        assert scenario.hardware is not None
        self.scenario = scenario
        self.hw = scenario.hardware
        self.scenario_path = scenario_path
        self.overrides = overrides
        self.daemon_log_level = daemon_log_level

    def start(self, children: Children, connect: Sequence[str]) -> None:
        """A daemon for every port of `[hardware].ports`, then the tracker bridge of `[hardware.tracker]`."""
        hw = self.hw
        for rid, port in hw.ports:
            cmd = daemon_command(
                self.scenario_path,
                self.overrides,
                rid,
                partner_of(self.scenario.robot_ids, rid),
                port,
                connect,
                hw.cell,
                HARDWARE_TRACKING_TIMEOUT_S,
                hw.protocol,
                hw.realtime,
                self.daemon_log_level,
            )
            children.start(rid, cmd, rid)
        if hw.tracker is not None:
            children.start("tracker", tracker_command(hw, list(connect)), TRACKER, infrastructure=True)

    def truth(self, children: Children, result: LoopResult) -> Truth:
        """No ground truth on hardware: the last sensed pose (NaN if the part was never sensed)."""
        nan = float("nan")
        return Truth(result.sensed_final if result.sensed_final is not None else (nan, nan, nan))


def hardware_cell(scenario: Scenario, keys_dir: Path | None, insecure: bool) -> tuple[HardwareSpec, CellKeys, BusPlan]:
    """The scenario's `[hardware]` cell, its keys and its bus plan (`bus_plan`, for the scenario's identities).

    Raises:
        ValueError: the scenario has no `[hardware]` section.
        SecurityError: the bus cannot be secured as asked.
    """
    hw = scenario.hardware
    if hw is None:
        msg = f"scenario {scenario.name!r} has no [hardware] section (cell, ports, listen, tracker)"
        raise ValueError(msg)
    keys = CellKeys(hw.cell)
    identities = cell_identities(scenario.robot_ids)
    return hw, keys, bus_plan(hw.listen, keys, keys_dir, insecure, identities, local_identities(hw))


def check_hardware(
    scenario: Scenario,
    scenario_path: Path,
    overrides: Sequence[str],
    settings: PreflightSettings,
    keys_dir: Path | None = None,
    insecure: bool = False,
    daemon_log_level: str = "warning",
    progress: Callable[[int, int], None] | None = None,
) -> list[CheckResult]:
    """`tandem check --backend hardware`: the daemons of `[hardware].ports` and the tracker bridge started as
    for a run, watched, e-stopped (unless a daemon runs on its robot) and judged.

    Raises:
        ValueError: the scenario has no `[hardware]` section.
        SecurityError: the bus cannot be secured as asked (`bus_plan`).
    """
    hw, keys, plan = hardware_cell(scenario, keys_dir, insecure)
    backend = HardwareBackend(scenario, scenario_path, overrides, daemon_log_level)
    started = {rid for rid, _port in hw.ports}
    on_board = [rid for rid in scenario.robot_ids if rid not in started]
    limits = replace(settings.limits, tracking_timeout_s=HARDWARE_TRACKING_TIMEOUT_S)
    return check_cell(scenario, keys, plan, backend, replace(settings, limits=limits), keys_dir, on_board, progress)


def run_hardware(
    scenario: Scenario,
    scenario_path: Path,
    overrides: list[str],
    model: TaskModel,
    seed: int,
    on_ready: Callable[[RunningCell], None] | None = None,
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
    _hw, keys, plan = hardware_cell(scenario, keys_dir, insecure)
    backend = HardwareBackend(scenario, scenario_path, overrides, daemon_log_level)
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
