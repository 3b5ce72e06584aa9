"""`tandem run [SCENARIO]` (or `--scenario FILE`): the main job, the assembly task through the whole runtime."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

from messages.scenario import Scenario
from tandem.bus.security import is_loopback
from tandem.cell.loop_stats import loop_line
from tandem.cli.options import (
    TASK_SCENARIO,
    add_cell_option,
    add_json_option,
    add_scenario_options,
    emit_json,
    endpoint,
    new_file,
    non_negative_int,
    output_place,
    positive_number,
    require_hardware_cell,
    scenario_path,
)
from tandem.cli.run_status import EventTally, StatusLine
from tandem.cli.task_progress import envelope_progress
from tandem.config.scenario_file import load_scenario
from tandem.errors import UsageError
from tandem.run.log import default_log_path, open_recorder
from tandem.run.preflight_checks import summary_json
from tandem.task.model import prepare_task

_log = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `tandem run`."""
    p = sub.add_parser("run", help="run the task end to end: coordinator, robot daemons, bases, tracker over Zenoh")
    add_scenario_options(p, positional=True, default=TASK_SCENARIO, set_example="task.E_p_m=0.2")
    p.add_argument("--backend", choices=("sim", "hardware"), default="sim", help="simulated or real cell")
    p.add_argument("--speed", type=positive_number, default=4.0, help="sim clock rate against real time (default: 4)")
    p.add_argument("--seed", type=non_negative_int, default=0, help="seed of the plan and of the simulated world")
    add_cell_option(p, "sim cell name: keys live under tandem/<cell>/ (hardware: [hardware].cell)")
    p.add_argument(
        "--log",
        type=new_file,
        default=None,
        metavar="PATH",
        help="MCAP log file (default: runs/<UTC time>-<scenario>.mcap)",
    )
    p.add_argument(
        "--keys",
        type=Path,
        default=None,
        metavar="DIR",
        help="hardware: the cell's certificates (`tandem keys DIR`): every process proves its identity (mTLS)",
    )
    p.add_argument(
        "--insecure",
        action="store_true",
        help="hardware: allow an unauthenticated bus on a non-loopback endpoint (an isolated network only)",
    )
    p.add_argument(
        "--skip-check",
        action="store_true",
        help="hardware: do not run the preflight (`tandem check`) first (logged, and noted in the run's summary)",
    )
    p.add_argument("--no-log", action="store_true", help="do not record the run")
    p.add_argument("--rerun", type=Path, default=None, metavar="OUT.rrd", help="stream the run into a Rerun recording")
    p.add_argument(
        "--foxglove",
        default=None,
        metavar="[HOST:]PORT",
        help="serve the run live to Foxglove (ws://HOST:PORT; loopback unless HOST says otherwise, which needs "
        "--insecure: it gives read access to the cell)",
    )
    p.add_argument(
        "--ros2-out",
        type=endpoint,
        default=None,
        metavar="ENDPOINT",
        help="publish the run's estimates, plan, scene and events as ROS 2 topics under /tandem on the ROS 2 graph "
        "whose Zenoh router is at ENDPOINT (rmw_zenohd, or zenoh-bridge-ros2dds's with --ros2-dialect bridge)",
    )
    p.add_argument(
        "--ros2-dialect",
        choices=("rmw_zenoh", "bridge"),
        default="rmw_zenoh",
        help="how --ros2-out speaks: rmw_zenoh (default) or zenoh-bridge-ros2dds's keys",
    )
    p.add_argument(
        "-v",
        "--verbose",
        action="store_true",
        default=argparse.SUPPRESS,  # so that `tandem -v run` keeps the global flag
        help="log every event of every process (the daemons' full log) instead of the status line",
    )
    add_json_option(p)
    p.set_defaults(run=run)


def foxglove_address(text: str | None, insecure: bool) -> tuple[str, int] | None:
    """`--foxglove [HOST:]PORT` as (host, port), refused off loopback without `--insecure` (None when not asked).

    Raises:
        UsageError: a malformed address, or one off loopback without `--insecure`.
    """
    if text is None:
        return None
    from tandem.run.foxglove_live import parse_address

    try:
        host, port = parse_address(text)
    except ValueError as err:
        raise UsageError(str(err)) from err
    if not is_loopback(f"tcp/{host}:{port}") and not insecure:
        msg = (
            f"--foxglove {text}: a view off loopback gives anyone who reaches {host} read access to the cell; "
            "serve it on loopback (PORT alone) or add --insecure on an isolated network"
        )
        raise UsageError(msg)
    return host, port


def hardware_preflight(args: argparse.Namespace, scenario: Scenario, path: Path) -> dict[str, Any]:
    """`tandem check` on the hardware cell before anything moves: its verdict (`{"ok": …, "failed": […]}`), or
    `{"ok": True, "skipped": True}` with `--skip-check` (logged as a warning). The checklist is printed on a ✗."""
    if args.skip_check:
        _log.warning("--skip-check: the hardware cell runs without its preflight (`tandem check`)")
        return {"ok": True, "skipped": True}
    from tandem.cli.commands.check import check_hardware_cell, checklist_lines
    from tandem.run.preflight import PreflightSettings

    print("preflight (tandem check) …", file=sys.stderr)
    results = check_hardware_cell(scenario, path, args.overrides, PreflightSettings(), args.keys, args.insecure)
    failed = [r.name for r in results if not r.ok]
    if failed:
        for line in checklist_lines(results):
            print(line)
        print(f"not running: the preflight failed ({', '.join(failed)}); fix the cell, or --skip-check")
        if args.json:
            emit_json({"success": False, "outcome": "preflight failed", "preflight": summary_json(results)})
    return {"ok": not failed, "failed": failed}


def run(args: argparse.Namespace) -> int:
    """Plan, run, print the summary; exit 0 on success, 1 when the task failed."""
    from tandem.run.hardware import run_hardware
    from tandem.run.sim import run_sim

    if args.no_log and args.log is not None:
        msg = "--log and --no-log exclude each other"
        raise UsageError(msg)
    path = scenario_path(args)
    scenario = load_scenario(path, args.overrides)
    log_path = None if args.no_log else (args.log or default_log_path(scenario))
    if log_path is not None and (why := output_place(log_path)) is not None:
        raise UsageError(f"--log {why}")  # before the planning, not after it
    if args.backend == "hardware":
        # Before seconds of planning, the same refusals `run_hardware` makes.
        require_hardware_cell(path, scenario, args.keys, args.insecure)
    foxglove_at = foxglove_address(args.foxglove, args.insecure)
    public_view = foxglove_at is not None and not is_loopback(f"tcp/{foxglove_at[0]}:{foxglove_at[1]}")
    if args.backend == "sim" and (args.keys is not None or (args.insecure and not public_view) or args.skip_check):
        msg = "--keys, --insecure and --skip-check are for --backend hardware (a sim run's bus admits its own processes"
        msg += " only, and `tandem check` checks a sim cell on request); --insecure also opens a --foxglove view"
        msg += " off loopback"
        raise UsageError(msg)
    preflight: dict[str, Any] = {}
    if args.backend == "hardware":
        preflight = hardware_preflight(args, scenario, path)
        if not preflight["ok"]:
            return 1
    with envelope_progress(enabled=not args.json) as progress:
        model = prepare_task(scenario, args.seed, progress)
    recorder = None
    if log_path is not None:
        try:
            recorder = open_recorder(log_path, scenario, args.seed, args.backend, args.speed, sys.argv)
        except FileExistsError as err:
            msg = f"--log {log_path}: the file exists; not overwriting it"
            raise UsageError(msg) from err
    verbose = bool(getattr(args, "verbose", False))
    if verbose:
        logging.getLogger().setLevel(min(logging.getLogger().level, logging.INFO))
    tally = EventTally()
    taps: list[Any] = [tally]
    if args.rerun is not None:
        from tandem.cli.rerun_live import RerunTap  # rerun-sdk costs 0.3 s to import: only when asked for

        taps.append(RerunTap(args.rerun, scenario))
    if foxglove_at is not None:
        from tandem.run.foxglove_live import FoxgloveTap

        fox = FoxgloveTap(foxglove_at[0], foxglove_at[1], scenario)
        print(f"Foxglove: ws://{fox.host}:{fox.port} (Open connection → Foxglove WebSocket)", file=sys.stderr)
        taps.append(fox)
    if args.ros2_out is not None:
        from tandem.run.ros2_out import Ros2Out

        try:
            taps.append(Ros2Out(args.ros2_out, scenario, dialect=args.ros2_dialect))
        except ConnectionError as err:
            raise UsageError(f"--ros2-out {args.ros2_out}: {err}") from err
    # With -v the log is the display; a status line would be torn by the log lines between its updates.
    status = StatusLine(enabled=not (verbose or args.json))
    level = "info" if verbose else "warning"
    summary: Any = None  # a RunSummary once the run returns
    try:
        if args.backend == "hardware":
            summary = run_hardware(
                scenario,
                path,
                args.overrides,
                model,
                args.seed,
                recorder=recorder,
                taps=taps,
                progress=status,
                daemon_log_level=level,
                keys_dir=args.keys,
                insecure=args.insecure,
            )
        else:
            summary = run_sim(
                scenario,
                path,
                args.overrides,
                model,
                args.seed,
                args.speed,
                args.cell,
                progress=status,
                recorder=recorder,
                taps=taps,
                daemon_log_level=level,
            )
        summary.events = tally.counts()
        summary.preflight = preflight
    finally:
        status.close()
        if recorder is not None:
            # The run's summary goes into the log it describes (`tandem logs info` shows it); an interrupted
            # run has none.
            recorder.close(None if summary is None else summary.to_json())
        for tap in taps:
            tap.close()
    assert summary is not None
    s = summary
    print(
        f"{scenario.name}: {'success' if s.success else 'FAILED'} ({s.outcome}); final error "
        f"{s.final_error_m * 100:.1f} cm, {s.final_error_deg:.1f}°; {s.primitives} primitives; "
        f"{s.duration_s:.0f} s wall, {s.sim_time_s:.0f} s sim; obstacle contact: {s.obstacle_contact}; "
        f"log: {s.log or 'none'}",
        file=sys.stdout,
    )
    if s.sim_slowdowns:
        print(
            f"sim clock: this host could not keep --speed {args.speed:g}; it slowed down {s.sim_slowdowns} times and "
            f"ran at {s.sim_speed:.1f} (the physics and the control are unchanged, only the wall time)",
            file=sys.stdout,
        )
    for rid, loop in s.control_loop.items():
        print(loop_line(rid, loop, "tracker frame in → wheel command written"), file=sys.stdout)
    for line in tally.lines():
        print(line, file=sys.stdout)
    for reason, by in s.dropped.items():
        print(f"dropped ({reason}): " + ", ".join(f"{who} {n}" for who, n in by.items()), file=sys.stdout)
    refused = ", ".join(f"{who} {n}" for who, n in s.rejected.items() if n)
    if refused:
        print(f"rejected messages: {refused} (malformed, oversized, implausible or refused schedules)", file=sys.stdout)
    if args.json:
        emit_json(s.to_json())
    return 0 if s.success else 1
