"""`tandem verify [PRIM ...]`: the Monte Carlo robustness check of §IV-B for each primitive.

Ranges of each primitive's samples are rolled out in parallel processes (`--jobs`) or on a Dask cluster's workers
(`--cluster`); each primitive's samples are fixed by (seed, name) and every sample's rollout by its own draws,
so the numbers do not depend on where or how many run at once.
"""

from __future__ import annotations

import argparse
import functools
import os
import time
from typing import Any

from messages.scenario import Scenario
from planner.robustness import Verification, rollout_range, sample_ranges, verification
from planner.rollout import RolloutResult
from tandem.cli.options import (
    add_distance_option,
    add_json_option,
    add_scenario_options,
    add_work_options,
    chosen_primitives,
    emit_json,
    non_negative_int,
    sample_count,
    scenario_as_measured,
)
from tandem.compute.work_pool import map_items


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `tandem verify`."""
    p = sub.add_parser("verify", help="Monte Carlo robustness check (Φ) of primitives against their bounds")
    p.add_argument("primitives", nargs="*", metavar="PRIM", help="primitives to check (default: all)")
    p.add_argument(
        "--samples", type=sample_count, default=300, metavar="N", help="samples per primitive (default: 300)"
    )
    p.add_argument("--seed", type=non_negative_int, default=0, metavar="S", help="random seed (default: 0)")
    add_distance_option(p)
    p.add_argument("--form", choices=("printed", "corrected"), default=None, help="bounds to compare against")
    add_work_options(p)
    add_scenario_options(p)
    add_json_option(p)
    p.set_defaults(run=run)


def _rollout_item(
    scenario: Scenario, samples: int, seed: int, distance: float | None, item: tuple[str, int, int]
) -> RolloutResult:
    """One work item: samples [lo, hi) of primitive `name`, fixed by (seed, name) and by nothing else."""
    name, lo, hi = item
    return rollout_range(scenario, name, samples, seed, distance, lo, hi)


def _run_all(scenario: Scenario, names: list[str], args: argparse.Namespace, show: bool) -> list[Verification]:
    from tqdm import tqdm

    # Ranges of each primitive's samples rather than whole primitives: a translation costs five rotations, and
    # with whole primitives one process idled while the other finished the dear ones.
    items = [(name, lo, hi) for name in names for lo, hi in sample_ranges(args.samples)]
    jobs = args.jobs or min(len(items), os.cpu_count() or 1)
    item = functools.partial(_rollout_item, scenario, args.samples, args.seed, args.distance)
    total = len(names) * args.samples

    def done(i: int) -> None:
        bar.update(items[i][2] - items[i][1])

    with tqdm(total=total, desc="verify", unit="sample", leave=False, disable=None if show else True) as bar:
        parts = map_items(item, items, jobs, args.cluster, done, label="verify")
    return [
        verification(
            scenario,
            name,
            args.seed,
            args.distance,
            args.form,
            RolloutResult.concatenate([r for (n, _, _), r in zip(items, parts, strict=True) if n == name]),
        )
        for name in names
    ]


def _range(box: dict[str, list[float]] | None, key: str, digits: int) -> str:
    if box is None:
        return "—"
    lo, hi = box[key]
    return f"[{lo:+.{digits}f}, {hi:+.{digits}f}]"


def print_table(results: list[dict[str, Any]]) -> None:
    """Human-readable summary of `verify` results."""
    print(
        f"{'prim':>7} {'d[m]':>5} {'N':>5} {'pass':>6} {'rate':>6} {'fail≤95%':>8}  "
        f"{'no_sol':>6} {'vertex':>6} {'contact':>7} {'force':>6} {'speed':>6}  {'maxF[N]':>7} {'multi':>5}  "
        f"{'out':>4}"
    )
    for r in results:
        f = r["failures"]
        print(
            f"{r['primitive']:>7} {r['distance_m']:5.2f} {r['samples']:5d} {r['passed']:6d} {r['pass_rate']:6.3f} "
            f"{r['failure_upper_95']:8.4f}  {f['no_solution']:6d} {f['vertex']:6d} {f['contact']:7d} "
            f"{f['force']:6d} {f['speed']:6d}  {r['max_force']:7.2f} {r['multi_solution_steps']:5d}  "
            f"{r['outside_bounds']:4d}"
        )
    print()
    form = results[0]["bounds_form"] if results else ""
    print(f"{'prim':>7}  {'observed x [m]':>18} {'observed y [m]':>18} {'observed θ [deg]':>18}   bounds ({form})")
    for r in results:
        b = r["bounds"]
        obs = r["observed"]
        frame = f", x along {b['frame_deg']:.0f}°" if b and b["frame_deg"] else ""
        bound_text = (
            f"x {_range(b, 'x', 3)}  y {_range(b, 'y', 3)}  θ {_range(b, 'theta_deg', 2)}  "
            f"({r['bounds_source']}{frame})"
            if b
            else f"undefined: {r['bounds_error']}"
        )
        print(
            f"{r['primitive']:>7}  {_range(obs, 'x', 3):>18} {_range(obs, 'y', 3):>18} "
            f"{_range(obs, 'theta_deg', 2):>18}   {bound_text}"
        )
    bad = [r["primitive"] for r in results if r["outside_bounds"]]
    if bad:
        print(
            f"\nWARNING: sampled outcomes fall outside the bounds of {' '.join(bad)}: those bounds are not conservative"
        )


def run(args: argparse.Namespace) -> int:
    """Check each primitive and print the table (or the JSON object)."""
    scenario = scenario_as_measured(args)
    names = chosen_primitives(scenario, args.primitives, "verify")
    started = time.perf_counter()
    results = _run_all(scenario, names, args, show=not args.json)
    records = [r.to_json() for r in results]
    wall = time.perf_counter() - started
    if args.json:
        emit_json(
            {
                "scenario": scenario.name,
                "samples": args.samples,
                "seed": args.seed,
                "wall_s": wall,
                "primitives": records,
            }
        )
    else:
        print(
            f"Robustness check: {scenario.name}, {args.samples} samples per primitive, seed {args.seed} ({wall:.1f} s)"
        )
        print_table(records)
    return 0
