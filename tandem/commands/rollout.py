"""`tandem rollout PRIM --distance D --nominal`: the nominal primitive under the mechanics alone."""

from __future__ import annotations

import argparse

from planner.robustness import rollout_nominal
from tandem.cli_common import (
    UsageError,
    add_json_option,
    add_primitive_arguments,
    add_scenario_options,
    emit_json,
    primitive_distance,
    progress_bar,
    scenario_from_args,
)


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `tandem rollout`."""
    p = sub.add_parser("rollout", help="push one primitive in simulation and report where the part ends up")
    add_primitive_arguments(p)
    p.add_argument(
        "--nominal",
        action="store_true",
        help="mechanics alone: nominal supports and friction, no sensing or actuation error",
    )
    add_scenario_options(p)
    add_json_option(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Run the nominal rollout and print the displacement in the primitive's start frame."""
    if not args.nominal:
        msg = (
            "closed-loop rollouts through the control stack arrive with issue #3; use --nominal for the mechanics alone"
        )
        raise UsageError(msg)
    scenario = scenario_from_args(args)
    _, d = primitive_distance(scenario, args.primitive, args.distance)
    with progress_bar(1, args.primitive, enabled=not args.json) as progress:
        result = rollout_nominal(scenario, args.primitive, d, progress)
    out = result.to_json()
    if args.json:
        emit_json(out)
    else:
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
