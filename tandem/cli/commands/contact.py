"""`tandem contact FILE.json [--scenario FILE]`: every solution of one quasi-static contact configuration.

The input (a JSON object in SI units; its keys are listed in `tandem.config.contact_input` and the README) is
read and checked by `tandem.config.contact_input`, on the scenario loader's rules. Keys it leaves out of
g_m_s2, contact_gap_m and smoothing are the scenario's `[mechanics]` values (`--scenario`).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from sim_backend.mechanics.compiled_solver import solve_contacts
from tandem.cli.options import add_json_option, add_scenario_options, emit_json, existing_file, scenario_from_args
from tandem.config.contact_input import ContactInput, build_contact_problem, read_contact_input


def solve_input(cfg: ContactInput) -> dict[str, Any]:
    """Every solution of the configuration, as the `--json` object."""
    problem, geometry = build_contact_problem(cfg)
    solutions = solve_contacts(problem)
    out = []
    for s in solutions.solutions(0):
        out.append(
            {
                "twist": list(s.twist),
                "lambda_n": list(s.lambda_n),
                "lambda_t": list(s.lambda_t),
                "modes": [m.label for m in s.modes],
                "indeterminate": s.indeterminate,
                "lambda_n_range": [list(r) for r in s.lambda_n_range],
                "force_max": list(s.force_max),
            }
        )
    contacts = [
        {
            "gap_m": float(geometry.gap[0, j]),
            "point": geometry.point[0, j].tolist(),
            "normal": geometry.normal[0, j].tolist(),
            "edge": int(geometry.edge[0, j]),
            "active": bool(problem.active[0, j]),
        }
        for j in range(2)
    ]
    return {
        "solutions": out,
        "count": len(out),
        "truncated": bool(solutions.truncated[0]),
        "contacts": contacts,
    }


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `tandem contact`."""
    p = sub.add_parser("contact", help="solve one contact configuration (JSON) and print every solution")
    p.add_argument(
        "file",
        type=existing_file,
        metavar="FILE.json",
        help="configuration file (JSON; format in the README and `tandem contact --help`); g_m_s2, contact_gap_m "
        "and smoothing left out of it are the scenario's [mechanics] values",
    )
    add_scenario_options(p, set_example="mechanics.g_m_s2=9.8")
    add_json_option(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Solve and print; exit 0 (also when there is no solution: that is a result)."""
    cfg = read_contact_input(Path(args.file), scenario_from_args(args).mechanics)
    result = solve_input(cfg)
    if not args.json:
        print(f"{result['count']} solution(s)")
        for k, s in enumerate(result["solutions"]):
            tw = s["twist"]
            print(
                f"  [{k}] modes {s['modes'][0]}/{s['modes'][1]}  twist v=({tw[0]:+.5f}, {tw[1]:+.5f}) m/s "
                f"ω={tw[2]:+.5f} rad/s  λ_n=({s['lambda_n'][0]:.4f}, {s['lambda_n'][1]:.4f}) N  "
                f"λ_t=({s['lambda_t'][0]:+.4f}, {s['lambda_t'][1]:+.4f}) N"
                + ("  (force family)" if s["indeterminate"] else "")
            )
        for j, c in enumerate(result["contacts"]):
            state = "" if c["active"] else " (inactive)"
            print(f"  contact {j + 1}: gap {c['gap_m'] * 1e3:.2f} mm on edge {c['edge']}{state}")
    if args.json:
        emit_json(result)
    return 0
