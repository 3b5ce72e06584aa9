"""`tandem trials SCENARIO --n N` (or `--scenario FILE`): N independent simulated runs of the whole task.

`--cell lockstep` (the default) steps the whole stack in one process per run (`tandem.lockstep`); `--cell runtime`
runs each through the whole runtime, as `tandem run --backend sim` does (router, coordinator, a daemon per robot on
an emulated base, the simulated cell; each run on its own loopback ports and cell name), several at once as the
cores allow. Run `i` of either is seeded the same way; the table is the same.
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import statistics
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from messages.scenario import Scenario
from tandem.cli.options import (
    add_json_option,
    add_scenario_options,
    add_work_options,
    emit_json,
    figure_file,
    measured_overrides,
    non_negative_int,
    positive_number,
    sample_count,
    scenario_path,
)
from tandem.cli.task_progress import envelope_progress
from tandem.compute.work_pool import map_items
from tandem.config.scenario_file import load_scenario
from tandem.errors import UsageError
from tandem.lockstep.trials import RunResult, run_task
from tandem.task.model import TaskModel, prepare_task

LOCKSTEP, RUNTIME = "lockstep", "runtime"
RUNTIME_SPEED = 20.0
"""`--cell runtime`'s default sim clock rate (the most it runs at: a busy host slows the clock, not the result)."""


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `tandem trials`."""
    p = sub.add_parser("trials", help="run the whole task N times in the simulated world and report success")
    add_scenario_options(p, positional=True, default=None, set_example="task.E_p_m=0.2")
    p.add_argument("--n", type=sample_count, default=10, metavar="N", help="runs (default: 10)")
    p.add_argument(
        "--seed", type=non_negative_int, default=0, metavar="S", help="seed of the plan and of every run (default: 0)"
    )
    p.add_argument(
        "--cell",
        choices=(LOCKSTEP, RUNTIME),
        default=LOCKSTEP,
        help="lockstep: the stack stepped in one process (default); runtime: each run through the whole runtime, "
        "as `tandem run` runs it",
    )
    p.add_argument(
        "--speed",
        type=positive_number,
        default=RUNTIME_SPEED,
        help=f"--cell runtime: sim clock rate against real time (default: {RUNTIME_SPEED:g})",
    )
    add_work_options(p)
    p.add_argument("--png", type=figure_file, default=None, metavar="FILE", help="draw every run's part trajectory")
    add_json_option(p)
    p.set_defaults(run=run)


def _run(scenario: Scenario, model: TaskModel, seed: int, run: int) -> RunResult:
    """One work item: run `run`, fixed by (seed, run index) and by nothing else (the model is shared)."""
    return run_task(scenario, model, seed, run)


def _run_runtime(
    scenario: Scenario, path: Path, overrides: tuple[str, ...], model: TaskModel, seed: int, speed: float, run: int
) -> RunResult:
    """One work item of `--cell runtime`: run `run` through the whole runtime, on a cell of its own."""
    from tandem.run.sim import run_sim

    cell = f"trials{os.getpid()}r{run}"
    s = run_sim(scenario, path, overrides, model, seed, speed, cell, daemon_log_level="warning", run=run)
    outcome = s.outcome if all(code == 0 for code in s.daemons.values()) else f"{s.outcome} (daemons {s.daemons})"
    return RunResult(
        run=run,
        success=s.success,
        outcome=outcome,
        final_error_m=s.final_error_m,
        final_error_deg=s.final_error_deg,
        obstacle_contact=s.obstacle_contact,
        primitives=s.records,
        model_violations=s.model_violations,
        sim_time_s=s.sim_time_s,
        max_force_N=math.nan,  # the world's log stays in the sim cell's process
        stall_steps=(0, 0),
        events={"sim_slowdowns": s.sim_slowdowns, "sim_command_waits": s.sim_command_waits},
        trajectory=np.zeros((0, 3)),
    )


def run_all(
    scenario: Scenario,
    model: TaskModel,
    n: int,
    seed: int,
    jobs: int,
    show: bool,
    cluster: str | None = None,
    runtime: tuple[Path, tuple[str, ...], float] | None = None,
) -> list[RunResult]:
    """Every run (in `jobs` processes, or on the Dask scheduler `cluster`), in run order.

    `runtime`: (scenario file, overrides, speed) to run each through the whole runtime instead of in lockstep.
    """
    from tqdm import tqdm

    if runtime is None:
        item = functools.partial(_run, scenario, model, seed)
    else:
        path, overrides, speed = runtime
        item = functools.partial(_run_runtime, scenario, path, overrides, model, seed, speed)
    with tqdm(total=n, desc="runs", unit="run", leave=False, disable=None if show else True, file=sys.stderr) as bar:
        # Runtime runs open Zenoh sessions: their processes are spawned, never forked (see `map_items`).
        method = None if runtime is None else "spawn"
        return map_items(item, range(n), jobs, cluster, lambda _i: bar.update(1), label="trials", start_method=method)


def _spread(values: list[float]) -> dict[str, float]:
    return {"median": statistics.median(values), "max": max(values)}


def summarize(results: list[RunResult], wall_s: float) -> dict[str, Any]:
    """The `--json` summary of a set of runs."""
    n = len(results)
    return {
        "runs": n,
        "success_rate": sum(r.success for r in results) / n,
        "successes": sum(r.success for r in results),
        "obstacle_contacts": sum(r.obstacle_contact for r in results),
        "model_violations": sum(r.model_violations for r in results),
        "final_error": {
            "position_m": _spread([r.final_error_m for r in results]),
            "heading_deg": _spread([r.final_error_deg for r in results]),
        },
        "primitives": _spread([float(len(r.primitives)) for r in results]),
        "sim_time_s": _spread([r.sim_time_s for r in results]),
        "outcomes": dict(Counter(r.outcome.split(":")[0] for r in results)),
        "wall_s": wall_s,
        "results": [r.to_json() for r in results],
    }


def run(args: argparse.Namespace) -> int:
    """Plan once, run N times, summarise (or emit JSON).

    Raises:
        UsageError: `--cell runtime` with `--png` (its trajectories stay in the runs' processes) or `--cluster`.
    """
    path = scenario_path(args)
    # A calibrated cell's residuals widen the uncertainty the trials draw from, as verify's and synthesize's
    # proofs do: the trials are then of the cell as measured (every run, lockstep or runtime, gets the bounds).
    overrides = [*args.overrides, *measured_overrides(load_scenario(path, args.overrides))]
    scenario = load_scenario(path, overrides)
    on_runtime = args.cell == RUNTIME
    if on_runtime and (args.png is not None or args.cluster is not None):
        msg = "--cell runtime runs on this machine and keeps no trajectories: no --png, no --cluster"
        raise UsageError(msg)
    started = time.perf_counter()
    with envelope_progress(enabled=not args.json) as progress:
        model = prepare_task(scenario, args.seed, progress)
    cores = os.cpu_count() or 1
    # A runtime run keeps about one core busy (its cell, two daemons, the coordinator): one per two cores.
    jobs = args.jobs or min(args.n, max(1, cores // 2) if on_runtime else cores)
    runtime = (path, tuple(overrides), args.speed) if on_runtime else None
    results = run_all(scenario, model, args.n, args.seed, jobs, not args.json, args.cluster, runtime)
    summary = summarize(results, time.perf_counter() - started)
    summary.update(
        {"scenario": scenario.name, "seed": args.seed, "cell": args.cell, "path": [list(s) for s in model.path.states]}
    )
    if on_runtime:
        summary["sim_slowdowns"] = sum(r.events.get("sim_slowdowns", 0) for r in results)
        summary["sim_command_waits"] = sum(r.events.get("sim_command_waits", 0) for r in results)
    if args.png is not None:
        from tandem.cli.task_plot import plot_runs

        plot_runs(args.png, scenario, model, results)
        summary["png"] = str(args.png)
    if args.json:
        emit_json(summary)
        return 0
    where = f"through the runtime at --speed {args.speed:g}" if on_runtime else "in lockstep"
    print(
        f"{scenario.name}: {summary['runs']} runs {where}, seed {args.seed}, path of {len(model.path.states)} states "
        f"({summary['wall_s']:.0f} s)"
    )
    print(
        f"{'run':>4} {'outcome':<12} {'err [m]':>8} {'err [°]':>8} {'prims':>6} {'viol':>5} "
        f"{'contact':>8} {'sim [s]':>8}"
    )
    for r in results:
        print(
            f"{r.run:4d} {r.outcome.split(':')[0]:<12} {r.final_error_m:8.3f} {r.final_error_deg:8.2f} "
            f"{len(r.primitives):6d} {r.model_violations:5d} {r.obstacle_contact!s:>8} {r.sim_time_s:8.0f}"
        )
    for r in results:
        if r.outcome.startswith("stuck"):
            print(f"  run {r.run}: {r.outcome}")
    fe = summary["final_error"]
    print(
        f"success {summary['successes']}/{summary['runs']} ({100.0 * summary['success_rate']:.1f} %), "
        f"obstacle contacts {summary['obstacle_contacts']}, model violations {summary['model_violations']}"
    )
    print(
        f"final error: position median {fe['position_m']['median']:.3f} m, max {fe['position_m']['max']:.3f} m; "
        f"heading median {fe['heading_deg']['median']:.2f}°, max {fe['heading_deg']['max']:.2f}°"
    )
    if math.isfinite(summary["primitives"]["median"]):
        print(
            f"primitives per run: median {summary['primitives']['median']:.0f}, max {summary['primitives']['max']:.0f}"
        )
    if args.png is not None:
        print(f"plot: {args.png}")
    return 0
