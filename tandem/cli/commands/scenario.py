"""`tandem scenario [FILE]` (or `--scenario FILE`): validate a scenario file and show what it resolves to."""

from __future__ import annotations

import argparse
import math

from geometry.part import PartGeometry
from tandem.cli.options import add_json_option, add_scenario_options, emit_json, scenario_from_args


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `tandem scenario`."""
    p = sub.add_parser("scenario", help="validate a scenario file and print the resolved values")
    add_scenario_options(p, positional=True)
    add_json_option(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Load (which validates) and summarise."""
    scenario = scenario_from_args(args)
    part = PartGeometry.from_spec(scenario.part)
    if args.json:
        emit_json(
            {
                "scenario": scenario.to_dict(),
                "derived": {
                    "area_m2": part.area_m2,
                    "radius_of_gyration_m": part.radius_of_gyration_m,
                    "circumradius_m": part.circumradius_m,
                },
            }
        )
        return 0
    print(f"{scenario.name}: {scenario.description}")
    print(
        f"  part: {len(scenario.part.vertices_m)} vertices, {scenario.part.mass_kg} kg, COM {scenario.part.com_m}, "
        f"area {part.area_m2:.4f} m², ρ_g {part.radius_of_gyration_m:.4f} m"
    )
    er = scenario.errors
    print(f"  errors: E_t {er.E_t_m} m, E_θ {math.degrees(er.E_theta_rad):g}°, E_d {er.E_d_m} m, E_v {er.E_v_m_s} m/s")
    listed = " ".join(f"{p.name}({p.kind}, d={p.distance_m:g} m)" for p in scenario.primitives)
    print("  primitives: " + (listed or "none (tandem synthesize makes them)"))
    return 0
