"""`tandem bounds PRIM --distance D`: the reachable-set box of a primitive (Eqs. 12–17)."""

from __future__ import annotations

import argparse

from planner.errors import BoundsError
from planner.robustness import primitive_bound
from tandem.cli.options import (
    add_json_option,
    add_primitive_arguments,
    add_scenario_options,
    emit_json,
    primitive_distance,
    scenario_from_args,
)
from tandem.errors import UsageError


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `tandem bounds`."""
    p = sub.add_parser("bounds", help="reachable-set bounds of a primitive after robot travel D")
    add_primitive_arguments(p)
    p.add_argument("--form", choices=("printed", "corrected"), default=None, help="equations as printed or corrected")
    add_scenario_options(p)
    add_json_option(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Print the box in the primitive's start frame."""
    scenario = scenario_from_args(args)
    _, d = primitive_distance(scenario, args.primitive, args.distance)
    form = args.form or scenario.bounds.form
    try:
        box, source = primitive_bound(scenario, args.primitive, d, form)
    except BoundsError as err:
        raise UsageError(str(err)) from err
    if box is None:  # only with envelopes=False, which this command never asks for
        msg = f"{args.primitive}: no bound at d = {d:g} m"
        raise UsageError(msg)
    out = box.to_json()
    if args.json:
        emit_json({**out, "primitive": args.primitive, "distance_m": d, "form": form, "source": source})
    else:
        frame = f", x along {out['frame_deg']:.0f}°" if box.frame_rad else ""
        print(f"{args.primitive} after d = {d:g} m ({form} bounds, {source}, start frame{frame}):")
        print(f"  x     [{out['x'][0]:+.4f}, {out['x'][1]:+.4f}] m")
        print(f"  y     [{out['y'][0]:+.4f}, {out['y'][1]:+.4f}] m")
        print(f"  theta [{out['theta_deg'][0]:+.3f}, {out['theta_deg'][1]:+.3f}] deg")
    return 0
