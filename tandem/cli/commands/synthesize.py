"""`tandem synthesize [SCENARIO] --out FILE.toml`: robust primitives for the scenario's part, found and checked.

For each wanted motion the coarse-to-fine Monte Carlo search of `planner.synthesis` picks the push that keeps Φ
in the most samples (then the tightest reachable-set box, then the largest force margin). The result is a
scenario that `extends` the input with the synthesised `[[primitives]]`, usable by every other command.
Candidates run in local processes (`--jobs`) or on a Dask cluster (`--cluster`); the result depends on the
seed, `--samples` and `--budget-s` only.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import time
from pathlib import Path
from typing import Any

from geometry.part import PartGeometry
from planner.synthesis import (
    DEFAULT_BUDGET_S,
    MOTIONS,
    MotionResult,
    SearchSettings,
    Stage,
    motion_candidates,
    motion_spec,
    part_motions,
    planned_work,
    synthesize_motion,
)
from tandem.cli.options import (
    add_json_option,
    add_scenario_options,
    add_work_options,
    derived_scenario_out,
    emit_json,
    int_at_least,
    non_negative_int,
    positive_number_at_most,
    scenario_as_measured,
    scenario_path,
    write_scenario_out,
)
from tandem.compute.work_pool import map_items
from tandem.config.rules import MAX_SAMPLES
from tandem.config.synthesis_file import carried_overrides, synthesized_scenario_text
from tandem.errors import UsageError

MAX_BUDGET_S = 86_400.0
"""The largest `--budget-s`: a day of search on the reference machine (the first round's candidates grow with it)."""


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `tandem synthesize`."""
    p = sub.add_parser("synthesize", help="find robust primitives for the scenario's part and write them as a scenario")
    add_scenario_options(p, positional=True)
    p.add_argument(
        "--motions",
        nargs="+",
        type=_motion,
        default=None,
        metavar="MOTION",
        help=f"motions to synthesise: {' '.join(MOTIONS)} or trDDD, a translation along body direction DDD° "
        "(default: every translation direction the part's edges allow, and both rotations)",
    )
    p.add_argument(
        "--samples",
        type=int_at_least(16, most=MAX_SAMPLES),
        default=SearchSettings().stages[-1].samples,
        metavar="N",
        help="samples per candidate in the last round (default: %(default)s)",
    )
    p.add_argument("--seed", type=non_negative_int, default=0, metavar="S", help="random seed (default: 0)")
    p.add_argument(
        "--budget-s",
        type=positive_number_at_most(MAX_BUDGET_S),
        default=DEFAULT_BUDGET_S,
        metavar="T",
        help="search effort for all six motions, as seconds on two cores of the reference machine; sets how many "
        "candidates the first round screens, never read from a clock (default: %(default)s)",
    )
    p.add_argument("--out", type=Path, required=True, metavar="FILE.toml", help="the scenario file to write")
    add_work_options(p)
    add_json_option(p)
    p.set_defaults(run=run)


def _motion(text: str) -> str:
    try:
        motion_spec(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from err
    return text


def _settings(samples: int, budget_s: float) -> SearchSettings:
    base = SearchSettings().scaled(budget_s)
    # The earlier rounds are the coarse ones: never more samples than the last.
    early = tuple(Stage(min(st.samples, samples), st.keep) for st in base.stages[:-1])
    stages = (*early, Stage(samples, base.stages[-1].keep))
    return dataclasses.replace(base, stages=stages)


def _print(result: dict[str, Any]) -> None:
    m = result["motion"]
    chosen = result["chosen"]
    rounds = "/".join(str(n) for n in result["candidates_per_round"])
    if chosen is None:
        print(f"{m:>7}  NO CANDIDATE  (the geometry admits no push; rejected {result['candidates_rejected']})")
        return
    p = chosen["primitive"]
    r1, r2 = p["robot1"], p["robot2"]
    verdict = "robust" if result["robust"] else "NOT ROBUST"
    fails = " ".join(f"{k} {v}" for k, v in chosen["failures"].items() if v)
    print(
        f"{m:>7}  {verdict:<10} {chosen['pass_rate'] * 100:6.1f} % of {chosen['samples']} "
        f"(fail ≤ {chosen['failure_upper_95'] * 100:4.1f} %)  maxF {chosen['max_force']:5.2f} N  "
        f"d {p['distance_m']} m  "
        f"r1 e{r1['vertex']} s {r1['s_m']:.3f} φ {r1['phi_rad']:+.2f} v {r1['v_m_s']}  "
        f"r2 e{r2['vertex']} s {r2['s_m']:.3f} φ {r2['phi_rad']:+.2f} v {r2['v_m_s']}  "
        f"[{result['candidates_generated']} candidates, rounds {rounds}]{'  ' + fails if fails else ''}"
    )
    if result["not_robust_at"]:
        longer = ", ".join(f"{t['pass_rate'] * 100:.1f} % at {t['distance_m']} m" for t in result["not_robust_at"])
        where = "longer pushes, searched first" if result["robust"] else "shorter pushes either"
        print(f"{'':>9}not robust at {where}: {longer}")
    if not result["robust"]:
        lim = result["limits"]
        front = ", ".join(f"{100 * a:.0f} %@{f:.1f} N" for a, f in lim["pareto_pass_rate_vs_peak_force"][:6])
        print(
            f"{'':>9}limits: least peak force of any candidate {lim['least_peak_force']:.2f} N (t_max "
            f"{lim['t_max']} N); pass rate vs peak force, first round: {front}"
        )


def run(args: argparse.Namespace) -> int:
    """Search every wanted motion, write the scenario, print the table (or the JSON object)."""
    scenario = scenario_as_measured(args)
    source = scenario_path(args)
    out: Path = args.out
    derived_scenario_out(out, source, "synthesised")
    try:
        carried_overrides(args.overrides)
    except ValueError as err:
        raise UsageError(str(err)) from err
    settings = _settings(args.samples, args.budget_s)
    part = PartGeometry.from_spec(scenario.part)
    if scenario.workspace is not None:
        # A part that cannot lie in the workspace has no robust primitive there, however its pushes behave.
        from planner.workspace import fits_in_workspace

        fits, w, h = fits_in_workspace(part.vertices, scenario.workspace.bounds_m)
        x0, y0, x1, y1 = scenario.workspace.bounds_m
        if not fits:
            msg = (
                f"{source}: the part ({w:.2f} × {h:.2f} m at its most compact heading) does not fit in the workspace"
                f" ({x1 - x0:.2f} × {y1 - y0:.2f} m) at any heading: nothing to synthesise"
            )
            raise UsageError(msg)
    motions = list(dict.fromkeys(args.motions or part_motions(part, settings)))
    jobs = args.jobs or (os.cpu_count() or 1)
    started = time.perf_counter()
    pools = {m: motion_candidates(scenario, part, m, settings) for m in motions}
    from tqdm import tqdm

    total = sum(planned_work(settings, len(pools[m][0])) for m in motions)
    results: list[MotionResult] = []
    with tqdm(total=total, desc="synthesize", unit="sample", leave=False, disable=True if args.json else None) as bar:

        def map_fn(fn: Any, items: Any, done: Any) -> list[Any]:
            return map_items(fn, items, jobs, args.cluster, done, label="synthesize")

        for m in motions:
            bar.set_postfix_str(m)
            results.append(synthesize_motion(scenario, part, m, args.seed, settings, map_fn, bar.update, pools[m]))
    wall = time.perf_counter() - started
    text = synthesized_scenario_text(scenario, source, out, results, args.overrides, args.seed, args.samples)
    write_scenario_out(out, text)
    records = [r.to_json(scenario.phi.t_max_N) for r in results]
    if args.json:
        emit_json(
            {
                "scenario": scenario.name,
                "out": str(out),
                "seed": args.seed,
                "samples": args.samples,
                "budget_s": args.budget_s,
                "wall_s": wall,
                "all_robust": all(r.robust for r in results),
                "motions": records,
            }
        )
    else:
        print(
            f"Synthesis: {scenario.name}, seed {args.seed}, {args.samples} samples in the last round, "
            f"{math.ceil(wall)} s → {out}"
        )
        for record in records:
            _print(record)
        bad = [r.motion for r in results if not r.robust]
        if bad:
            print(f"\nNot robust: {' '.join(bad)} (written with a comment saying so; see the limits above)")
    return 0
