"""`tandem plan SCENARIO` (or `--scenario FILE`): the OMPL path of a task and its nominal primitive plan."""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from planner.path_planning import rotation_cost
from tandem.cli.options import (
    add_json_option,
    add_scenario_options,
    emit_json,
    figure_file,
    non_negative_int,
    scenario_from_args,
)
from tandem.cli.task_progress import envelope_progress
from tandem.task.model import prepare_task
from tandem.task.nominal_plan import nominal_plan


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `tandem plan`."""
    p = sub.add_parser("plan", help="plan a collision-free path for the part and the primitives that follow it")
    add_scenario_options(p, positional=True, default=None, set_example="task.E_p_m=0.2")
    p.add_argument("--seed", type=non_negative_int, default=0, metavar="S", help="planner and model seed (default: 0)")
    p.add_argument(
        "--png", type=figure_file, default=None, metavar="FILE", help="draw the plan (like the paper's Fig. 10)"
    )
    add_json_option(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Plan, dry-run the tracker, print (or emit JSON), optionally draw."""
    scenario = scenario_from_args(args)
    with envelope_progress(enabled=not args.json) as progress:
        model = prepare_task(scenario, args.seed, progress)
    plan = nominal_plan(scenario, model, args.seed)
    path = model.path
    out: dict[str, Any] = {
        "scenario": scenario.name,
        "seed": args.seed,
        "planner": path.planner,
        "room": path.room,
        "path": [list(s) for s in path.states],
        "path_length_m": path.length_m(),
        "path_turning_deg": math.degrees(rotation_cost(path.states)),
        "planning_time_s": path.planning_time_s,
        "primitives": [step.to_json() for step in plan.steps],
        "nominal_outcome": plan.outcome,
    }
    if args.png is not None:
        from tandem.cli.task_plot import plot_plan

        plot_plan(args.png, scenario, model, plan)
        out["png"] = str(args.png)
    if args.json:
        emit_json(out)
    else:
        _print(out)
    if plan.outcome != "goal":
        print(f"tandem: the nominal plan does not reach the goal: {plan.outcome}", file=sys.stderr)
        return 1
    return 0


def _print(out: dict[str, Any]) -> None:
    print(
        f"{out['scenario']}: {out['planner']} path of {len(out['path'])} states, {out['path_length_m']:.2f} m and "
        f"{out['path_turning_deg']:.0f}° of turning, planned in {out['planning_time_s']:.2f} s "
        f"(room for corrections: {'yes' if out['room'] == 'corrections' else 'no, pushes only'})"
    )
    for x, y, th in out["path"]:
        print(f"  ({x:7.3f}, {y:7.3f}, {math.degrees(th):+7.1f}°)")
    print(f"nominal plan: {len(out['primitives'])} primitives, {out['nominal_outcome']}")
    print(f"{'#':>3} {'primitive':>9} {'d [m]':>6} {'mode':>8}  start (x, y, θ°)            box x / y [m], θ [°]")
    for k, p in enumerate(out["primitives"]):
        b = p["bounds"]
        sx, sy, sth = p["start"]
        print(
            f"{k:3d} {p['primitive']:>9} {p['distance']:6.3f} {p['mode']:>8}  ({sx:6.3f}, {sy:6.3f}, {sth:+6.1f})  "
            f"[{b['x'][0]:+.3f}, {b['x'][1]:+.3f}] / [{b['y'][0]:+.3f}, {b['y'][1]:+.3f}], "
            f"[{b['theta_deg'][0]:+.1f}, {b['theta_deg'][1]:+.1f}]"
        )
    if "png" in out:
        print(f"plot: {out['png']}")
