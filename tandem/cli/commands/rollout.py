"""`tandem rollout PRIM`: push one primitive in simulation and report where the part ends up.

`--nominal`: the mechanics alone (nominal supports and friction, no errors). Otherwise `--trials N` closed-loop
trials through the whole stack in lockstep simulation (tracker noise → estimator → follower → bases → mechanics),
each with fresh supports, friction, tracker biases and velocity errors; trials run in parallel processes (or on a
Dask cluster's workers, `--cluster`) and are fixed by (seed, trial index).
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from geometry.linalg import sum_in_order
from messages.scenario import Scenario
from planner.bounds import Box, reachable_box
from planner.errors import BoundsError
from planner.primitives import scenario_primitive
from planner.robustness import rollout_nominal
from tandem.cli.options import (
    add_json_option,
    add_primitive_arguments,
    add_scenario_options,
    add_work_options,
    emit_json,
    figure_file,
    non_negative_int,
    primitive_distance,
    progress_bar,
    sample_count,
    scenario_from_args,
)
from tandem.compute.work_pool import map_items
from tandem.lockstep.simulation import TrialResult, run_trial


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `tandem rollout`."""
    p = sub.add_parser("rollout", help="push one primitive in simulation and report where the part ends up")
    add_primitive_arguments(p)
    p.add_argument(
        "--nominal",
        action="store_true",
        help="mechanics alone: nominal supports and friction, no sensing or actuation error",
    )
    p.add_argument("--trials", type=sample_count, default=10, metavar="N", help="closed-loop trials (default: 10)")
    p.add_argument("--seed", type=non_negative_int, default=0, metavar="S", help="random seed (default: 0)")
    add_work_options(p)
    p.add_argument(
        "--png", type=figure_file, default=None, metavar="FILE", help="plot the part trajectories over the bounds"
    )
    add_scenario_options(p)
    add_json_option(p)
    p.set_defaults(run=run)


def _trial(scenario: Scenario, primitive: str, distance: float, seed: int, box: Box | None, trial: int) -> TrialResult:
    """One work item: trial `trial`, fixed by (seed, trial index) and by nothing else."""
    return run_trial(scenario, primitive, distance, seed, trial, box)


def _ranges(values: list[list[float]]) -> dict[str, list[float]] | None:
    if not values:
        return None
    arr = np.array(values)
    return {
        "x": [float(arr[:, 0].min()), float(arr[:, 0].max())],
        "y": [float(arr[:, 1].min()), float(arr[:, 1].max())],
        "theta_deg": [float(arr[:, 2].min()), float(arr[:, 2].max())],
    }


def run_trials(
    scenario: Scenario,
    primitive: str,
    distance: float,
    trials: int,
    seed: int,
    jobs: int,
    show: bool,
    cluster: str | None = None,
) -> tuple[list[TrialResult], Box | None, str | None]:
    """Every trial (in `jobs` processes, or on the Dask scheduler `cluster`) and the bounds they are compared with."""
    from tqdm import tqdm

    part, prim = scenario_primitive(scenario, primitive)
    try:
        box: Box | None = reachable_box(scenario, part, prim, distance)
        bounds_error = None
    except BoundsError as err:
        box, bounds_error = None, str(err)
    item = functools.partial(_trial, scenario, primitive, distance, seed, box)
    with tqdm(total=trials, desc=primitive, unit="trial", leave=False, disable=None if show else True) as bar:
        results = map_items(item, range(trials), jobs, cluster, lambda _i: bar.update(1), label="rollout")
    return results, box, bounds_error


def summarize(results: list[TrialResult], box: Box | None, bounds_error: str | None, wall_s: float) -> dict[str, Any]:
    """The `--json` summary of a set of trials."""
    records = [r.to_json() for r in results]
    inside = [r.inside for r in results if r.inside is not None]
    sim = sum_in_order(r.sim_time_s for r in results)
    return {
        "trials": len(results),
        "inside_rate": (sum(inside) / len(inside)) if inside else None,
        "contacts_held_rate": sum(r.contacts_held for r in results) / len(results),
        "observed": _ranges([rec["final"] for rec in records]),
        "measured": _ranges([rec["measured"] for rec in records]),
        "bounds": None if box is None else box.to_json(),
        "bounds_error": bounds_error,
        "max_force": max(r.max_force_N for r in results),
        "no_solution_steps": sum(r.no_solution_steps for r in results),
        "sim_time_s": sim,
        "wall_s": wall_s,
        "results": records,
    }


def plot_trials(path: Path, primitive: str, distance: float, results: list[TrialResult], box: Box | None) -> None:
    """Part COM paths in the sensed start frame over the reachable-set box, like the paper's Fig. 9."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    fig, (ax, axt) = plt.subplots(1, 2, figsize=(11, 5), gridspec_kw={"width_ratios": [1.4, 1]})
    span = max(float(np.ptp(np.concatenate([r.path[:, :2] for r in results]), axis=0).max()), 0.05)
    for r in results:
        color = "tab:blue" if r.inside in (True, None) else "tab:red"
        ax.plot(r.path[:, 0], r.path[:, 1], color=color, lw=0.8, alpha=0.7)
        ax.plot(*r.final[:2], "o", color=color, ms=3)
        # A short arrow along the part's final x axis shows its heading.
        length = 0.06 * span
        ax.annotate(
            "",
            xy=(r.final[0] + length * math.cos(r.final[2]), r.final[1] + length * math.sin(r.final[2])),
            xytext=r.final[:2],
            arrowprops={"arrowstyle": "->", "color": color, "lw": 0.8},
        )
        axt.plot(
            np.arange(len(r.path)) * r.sim_time_s / max(len(r.path), 1), np.degrees(r.path[:, 2]), color=color, lw=0.8
        )
    if box is not None:
        ax.add_patch(
            Polygon(
                [
                    box.to_start(x, y)
                    for x, y in ((box.x[0], box.y[0]), (box.x[1], box.y[0]), (box.x[1], box.y[1]), (box.x[0], box.y[1]))
                ],
                closed=True,
                fill=False,
                ec="k",
                ls="--",
                label="reachable-set bound",
            )
        )
        for th in box.theta:
            axt.axhline(math.degrees(th), color="k", ls="--", lw=0.8)
    inside = [r.inside for r in results if r.inside is not None]
    rate = f", {sum(inside)}/{len(inside)} inside" if inside else ""
    ax.set_title(f"{primitive}, d = {distance:g} m: part COM in the sensed start frame{rate}")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.plot(0, 0, "k+", ms=10)
    ax.legend(loc="best")
    axt.set_title("part orientation θ over the trial")
    axt.set_xlabel("time [s]")
    axt.set_ylabel("θ [deg]")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    """Nominal rollout or closed-loop trials; print the summary (or the JSON object)."""
    scenario = scenario_from_args(args)
    _, d = primitive_distance(scenario, args.primitive, args.distance)
    if args.nominal:
        with progress_bar(1, args.primitive, enabled=not args.json) as progress:
            result = rollout_nominal(scenario, args.primitive, d, progress)
        out = result.to_json()
        if args.json:
            emit_json(out)
            return 0
        dx, dy, dth = out["final"]
        print(f"{args.primitive} nominal, d = {d:g} m, {result.steps} steps of {scenario.mechanics.dt_s:g} s")
        print(f"  final displacement (start frame): x {dx:+.4f} m  y {dy:+.4f} m  theta {dth:+.3f} deg")
        print(
            f"  most solutions at one step: {result.solutions_max}   largest contact force: {result.max_force_N:.3f} N"
        )
        if result.phi_failure is None:
            print("  Φ holds at every step (at the nominal μ_s)")
        else:
            print(f"  Φ first fails at step {result.phi_failure_step}: {result.phi_failure}")
        return 0
    jobs = args.jobs or min(args.trials, os.cpu_count() or 1)
    started = time.perf_counter()
    results, box, bounds_error = run_trials(
        scenario, args.primitive, d, args.trials, args.seed, jobs, not args.json, args.cluster
    )
    summary = summarize(results, box, bounds_error, time.perf_counter() - started)
    summary.update({"primitive": args.primitive, "distance_m": d, "seed": args.seed})
    if args.png is not None:
        plot_trials(args.png, args.primitive, d, results, box)
        summary["png"] = str(args.png)
    if args.json:
        emit_json(summary)
        return 0
    print(
        f"{args.primitive}, d = {d:g} m: {len(results)} closed-loop trials, seed {args.seed} "
        f"({summary['sim_time_s']:.0f} s simulated in {summary['wall_s']:.1f} s)"
    )
    print(f"{'trial':>5} {'x [m]':>8} {'y [m]':>8} {'θ [deg]':>8}  inside  held  {'maxF [N]':>8}  events")
    for r in summary["results"]:
        fx, fy, fth = r["final"]
        ev = " ".join(f"{k}×{v}" for k, v in r["events"].items())
        print(
            f"{r['trial']:5d} {fx:8.4f} {fy:8.4f} {fth:8.3f}  {r['inside']!s:>6}  {r['contacts_held']!s:>4}  "
            f"{r['max_force']:8.3f}  {ev}"
        )
    b = summary["bounds"]
    if b:
        print(
            f"bounds: x [{b['x'][0]:+.3f}, {b['x'][1]:+.3f}]  y [{b['y'][0]:+.3f}, {b['y'][1]:+.3f}]  "
            f"θ [{b['theta_deg'][0]:+.2f}, {b['theta_deg'][1]:+.2f}]"
        )
    else:
        print(f"bounds: undefined ({bounds_error})")
    rate = summary["inside_rate"]
    print(
        f"inside rate {rate:.3f}" if rate is not None else "inside rate: —",
        f"   contacts held {summary['contacts_held_rate']:.3f}",
    )
    if args.png is not None:
        print(f"plot: {args.png}")
    return 0
