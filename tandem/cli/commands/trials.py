"""`tandem trials SCENARIO --n N` (or `--scenario FILE`): N independent simulated runs of the whole task."""

from __future__ import annotations

import argparse
import functools
import math
import os
import statistics
import sys
import time
from collections import Counter
from typing import Any

from messages.scenario import Scenario
from tandem.cli.options import (
    add_json_option,
    add_scenario_options,
    add_work_options,
    emit_json,
    figure_file,
    non_negative_int,
    sample_count,
    scenario_from_args,
)
from tandem.cli.task_progress import envelope_progress
from tandem.compute.work_pool import map_items
from tandem.lockstep.trials import RunResult, run_task
from tandem.task.model import TaskModel, prepare_task


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `tandem trials`."""
    p = sub.add_parser("trials", help="run the whole task N times in the simulated world and report success")
    add_scenario_options(p, positional=True, default=None, set_example="task.E_p_m=0.2")
    p.add_argument("--n", type=sample_count, default=10, metavar="N", help="runs (default: 10)")
    p.add_argument(
        "--seed", type=non_negative_int, default=0, metavar="S", help="seed of the plan and of every run (default: 0)"
    )
    add_work_options(p)
    p.add_argument("--png", type=figure_file, default=None, metavar="FILE", help="draw every run's part trajectory")
    add_json_option(p)
    p.set_defaults(run=run)


def _run(scenario: Scenario, model: TaskModel, seed: int, run: int) -> RunResult:
    """One work item: run `run`, fixed by (seed, run index) and by nothing else (the model is shared)."""
    return run_task(scenario, model, seed, run)


def run_all(
    scenario: Scenario, model: TaskModel, n: int, seed: int, jobs: int, show: bool, cluster: str | None = None
) -> list[RunResult]:
    """Every run (in `jobs` processes, or on the Dask scheduler `cluster`), in run order."""
    from tqdm import tqdm

    item = functools.partial(_run, scenario, model, seed)
    with tqdm(total=n, desc="runs", unit="run", leave=False, disable=None if show else True, file=sys.stderr) as bar:
        return map_items(item, range(n), jobs, cluster, lambda _i: bar.update(1), label="trials")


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
    """Plan once, run N times, summarise (or emit JSON)."""
    scenario = scenario_from_args(args)
    started = time.perf_counter()
    with envelope_progress(enabled=not args.json) as progress:
        model = prepare_task(scenario, args.seed, progress)
    jobs = args.jobs or min(args.n, os.cpu_count() or 1)
    results = run_all(scenario, model, args.n, args.seed, jobs, not args.json, args.cluster)
    summary = summarize(results, time.perf_counter() - started)
    summary.update({"scenario": scenario.name, "seed": args.seed, "path": [list(s) for s in model.path.states]})
    if args.png is not None:
        from tandem.cli.task_plot import plot_runs

        plot_runs(args.png, scenario, model, results)
        summary["png"] = str(args.png)
    if args.json:
        emit_json(summary)
        return 0
    print(
        f"{scenario.name}: {summary['runs']} runs, seed {args.seed}, path of {len(model.path.states)} states "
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
