"""`tandem crosscheck [PRIM ...]`: each primitive pushed in MuJoCo beside the quasi-static rollout, compared.

MuJoCo's robots drive the quasi-static rollout's own robot paths, `--speed-scale K` times faster (the same
travel in 1/K of the time): at K = 1 the part's inertia is small beside its support friction and the engines
should agree; raising K shows where the quasi-static assumption stops holding (docs/crosscheck.md). Exits 0 when
every push agrees within the tolerance, 1 when any differs, 2 on bad input.
"""

from __future__ import annotations

import argparse
import math
import time
from typing import TYPE_CHECKING, Any

from tandem.cli.options import (
    add_distance_option,
    add_json_option,
    add_scenario_options,
    chosen_primitives,
    emit_json,
    non_negative_int,
    positive_number,
    primitive_distance,
    progress_bar,
    sample_count,
    scenario_from_args,
)
from tandem.errors import UsageError

if TYPE_CHECKING:
    from crosscheck.compare import PrimitiveComparison, Tolerance

MISSING_MUJOCO = "mujoco is not installed: install the `mujoco` extra (pip install 'tandem-push[mujoco]')"


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `tandem crosscheck`."""
    p = sub.add_parser(
        "crosscheck", help="push primitives in MuJoCo beside the quasi-static rollout and compare the outcomes"
    )
    p.add_argument("primitives", nargs="*", metavar="PRIM", help="primitives to check (default: all)")
    p.add_argument(
        "--speed-scale",
        type=positive_number,
        default=1.0,
        metavar="K",
        help="MuJoCo's robots drive K times the primitive's speeds, for the same travel (default: 1)",
    )
    p.add_argument(
        "--samples",
        type=sample_count,
        default=None,
        metavar="N",
        help="compare N draws of the uncertainty set (those of `tandem verify --seed S`) instead of the nominal push",
    )
    p.add_argument("--seed", type=non_negative_int, default=0, metavar="S", help="seed of the draws (default: 0)")
    add_distance_option(p)
    p.add_argument(
        "--tolerance-m",
        type=positive_number,
        default=None,
        metavar="X",
        help="largest |Δ(x, y)| of the final poses that still agrees [m] (default: 0.01)",
    )
    p.add_argument(
        "--tolerance-deg",
        type=positive_number,
        default=None,
        metavar="Y",
        help="largest |Δθ| of the final poses that still agrees [deg] (default: 1)",
    )
    add_scenario_options(p)
    add_json_option(p)
    p.set_defaults(run=run)


def _tolerance(args: argparse.Namespace) -> Tolerance:
    from crosscheck.compare import DEFAULT_ANGLE_TOLERANCE_RAD, DEFAULT_POSITION_TOLERANCE_M, Tolerance

    return Tolerance(
        position_m=DEFAULT_POSITION_TOLERANCE_M if args.tolerance_m is None else args.tolerance_m,
        angle_rad=DEFAULT_ANGLE_TOLERANCE_RAD if args.tolerance_deg is None else math.radians(args.tolerance_deg),
    )


def _pose(p: list[float]) -> str:
    return f"{p[0]:+8.4f} {p[1]:+8.4f} {p[2]:+8.2f}"


def print_table(records: list[dict[str, Any]]) -> None:
    """Human-readable table: per primitive its worst push (the nominal one unless --samples)."""
    print(
        f"{'prim':>7} {'v[m/s]':>6} {'N':>4}  {'quasi-static x y θ[deg]':>26}  {'MuJoCo x y θ[deg]':>26}  "
        f"{'|Δpos|cm':>8} {'|Δθ|deg':>7}  {'Φ(qs)':>11}  verdict"
    )
    for r in records:
        worst = r["samples"][r["worst_sample"]]
        n = len(r["samples"])
        verdict = "agree" if r["agrees"] else "DIFFERS" + (f" ({r['differing']}/{n})" if n > 1 else "")
        print(
            f"{r['primitive']:>7} {r['speed_m_s']:6.3f} {n:4d}  {_pose(worst['quasi_static']):>26}  "
            f"{_pose(worst['mujoco']):>26}  {worst['delta_position_cm']:8.2f} {worst['delta_angle_deg']:7.2f}  "
            f"{worst['phi_failure'] or 'kept':>11}  {verdict}"
        )


def run(args: argparse.Namespace) -> int:
    """Crosscheck each primitive and print the table (or the JSON object); 1 when any push differs."""
    scenario = scenario_from_args(args)
    names = chosen_primitives(scenario, args.primitives, "crosscheck")
    for name in names:
        primitive_distance(scenario, name, args.distance)  # a bad --distance is a usage error before any work
    try:
        from crosscheck.compare import crosscheck_primitive
    except ModuleNotFoundError as err:
        if err.name is not None and err.name.split(".")[0] == "mujoco":
            raise UsageError(MISSING_MUJOCO) from err
        raise
    tolerance = _tolerance(args)
    started = time.perf_counter()
    results: list[PrimitiveComparison] = []
    for name in names:
        with progress_bar(args.samples or 1, f"crosscheck {name}", enabled=not args.json) as progress:
            results.append(
                crosscheck_primitive(
                    scenario,
                    name,
                    speed_scale=args.speed_scale,
                    samples=args.samples,
                    seed=args.seed,
                    distance_m=args.distance,
                    tolerance=tolerance,
                    progress=progress,
                )
            )
    wall = time.perf_counter() - started
    records = [r.to_json(tolerance) for r in results]
    agrees = all(r.agrees for r in results)
    if args.json:
        emit_json(
            {
                "scenario": scenario.name,
                "speed_scale": args.speed_scale,
                "samples": args.samples,
                "seed": args.seed,
                "tolerance_m": tolerance.position_m,
                "tolerance_deg": math.degrees(tolerance.angle_rad),
                "agrees": agrees,
                "wall_s": wall,
                "primitives": records,
            }
        )
    else:
        what = "the nominal push" if args.samples is None else f"{args.samples} samples (seed {args.seed})"
        print(
            f"Crosscheck: {scenario.name}, MuJoCo at {args.speed_scale:g}× the primitives' speeds, {what}; "
            f"tolerance {100.0 * tolerance.position_m:g} cm, {math.degrees(tolerance.angle_rad):g}° ({wall:.1f} s)"
        )
        print_table(records)
        print("all agree" if agrees else "the engines DIFFER: the quasi-static assumption does not hold there")
    return 0 if agrees else 1
