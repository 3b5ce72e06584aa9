"""`tandem check SCENARIO [--backend sim|hardware]`: the preflight, before anything moves.

Starts the cell's processes as a run would (the simulated cell of `--seed` and its daemons, or the daemons of
`[hardware].ports` and the tracker bridge), sends no schedule, and checks what a run takes for granted
(`tandem.run.preflight`): the tracker sees every body at its rate with fresh, plausible poses; each base answers
and has charge; the tracker's latency and jitter fit the scenario's E_t; every daemon host's clock agrees with
this one's; an operator e-stop stops every base within 300 ms; every daemon runs this scenario; the certificates
are valid and not about to expire. Prints a checklist (✓/✗ and the number behind each) and exits 1 on any ✗.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from messages.scenario import Scenario
from tandem.cli.commands.sim_cell import check_fault_names
from tandem.cli.options import (
    TASK_SCENARIO,
    add_cell_option,
    add_json_option,
    add_scenario_options,
    emit_json,
    non_negative_int,
    positive_number,
    progress_bar,
    require_hardware_cell,
    scenario_path,
)
from tandem.config.scenario_file import load_scenario
from tandem.errors import UsageError
from tandem.run.preflight_checks import CheckResult, summary_json

if TYPE_CHECKING:
    from tandem.run.preflight import PreflightSettings


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `tandem check`."""
    p = sub.add_parser("check", help="preflight: tracker, bases, timing, clocks, e-stop, scenario, credentials")
    add_scenario_options(p, positional=True, default=TASK_SCENARIO, set_example="sim_cell.latency_max_s=0.06")
    p.add_argument("--backend", choices=("sim", "hardware"), default="sim", help="simulated or real cell")
    p.add_argument("--seed", type=non_negative_int, default=0, help="sim: seed of the simulated cell and its errors")
    add_cell_option(p, "sim cell name: keys live under tandem/<cell>/ (hardware: [hardware].cell)")
    p.add_argument(
        "--window",
        type=positive_number,
        default=2.0,
        metavar="S",
        help="seconds of tracking to watch (cell time; default: 2)",
    )
    p.add_argument(
        "--estop-on-board",
        action="store_true",
        help="hardware: press the e-stop even when a robot's daemon runs on board (it then stays stopped until "
        "it is restarted)",
    )
    p.add_argument(
        "--hide",
        action="append",
        default=[],
        metavar="BODY",
        help="sim: the tracker never sees BODY (to see the check fail as on a broken cell; repeatable)",
    )
    p.add_argument(
        "--switch-off",
        action="append",
        default=[],
        metavar="ROBOT",
        help="sim: ROBOT's base is switched off (repeatable)",
    )
    p.add_argument("--keys", type=Path, default=None, metavar="DIR", help="hardware: the cell's certificates")
    p.add_argument("--insecure", action="store_true", help="hardware: an unauthenticated bus off loopback")
    add_json_option(p)
    p.set_defaults(run=run)


def checklist_lines(results: list[CheckResult]) -> list[str]:
    """The checklist as text: one line per check, ✓ or ✗, the number, what it was judged against."""
    width = max(len(r.name) for r in results)
    return [f"{'✓' if r.ok else '✗'} {r.name:<{width}}  {r.value}   [{r.limit}]" for r in results]


def run(args: argparse.Namespace) -> int:
    """Run the preflight; exit 0 when every check passed, 1 otherwise."""
    from tandem.run.preflight import PreflightSettings

    path = scenario_path(args)
    scenario = load_scenario(path, args.overrides)
    settings = PreflightSettings(window_s=args.window, estop_on_board=args.estop_on_board)
    if args.backend == "hardware":
        if args.hide or args.switch_off:
            msg = "--hide and --switch-off break the simulated cell (--backend sim)"
            raise UsageError(msg)
        with progress_bar(5, "preflight", enabled=not args.json) as progress:
            results = check_hardware_cell(scenario, path, args.overrides, settings, args.keys, args.insecure, progress)
    else:
        if args.keys is not None or args.insecure:
            msg = "--keys and --insecure are for --backend hardware (a sim cell's bus admits its own processes only)"
            raise UsageError(msg)
        from tandem.run.sim import check_sim

        faults = [a for body in args.hide for a in ("--hide", body)]
        faults += [a for robot in args.switch_off for a in ("--switch-off", robot)]
        check_fault_names(scenario.robot_ids, args.hide, args.switch_off)
        with progress_bar(5, "preflight", enabled=not args.json) as progress:
            results = check_sim(
                scenario, path, args.overrides, args.seed, settings, args.cell, faults, progress=progress
            )
    print(f"tandem check: {scenario.name} ({args.backend})")
    for line in checklist_lines(results):
        print(line)
    failed = [r.name for r in results if not r.ok]
    print(
        f"{len(results) - len(failed)} of {len(results)} passed" + (f"; failed: {', '.join(failed)}" if failed else "")
    )
    if args.json:
        emit_json(summary_json(results))
    return 1 if failed else 0


def check_hardware_cell(
    scenario: Scenario,
    path: Path,
    overrides: list[str],
    settings: PreflightSettings,
    keys: Path | None,
    insecure: bool,
    progress: Callable[[int, int], None] | None = None,
) -> list[CheckResult]:
    """`--backend hardware`: the scenario's `[hardware]` cell, its bus secured as a run's would be.

    Raises:
        UsageError: no `[hardware]` section, or a bus that cannot be secured as asked.
    """
    from tandem.run.hardware import check_hardware

    require_hardware_cell(path, scenario, keys, insecure)  # before any process starts, as `tandem run` does
    return check_hardware(scenario, path, overrides, settings, keys, insecure, progress=progress)
