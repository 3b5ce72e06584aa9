"""The assembly task: planning time over 20 seeds, and whole simulated runs per minute.

Planning: `plan_path` for `tandem/scenarios/assembly.toml` with seeds 0–19 (median and max), against one bare
RRTConnect solve of the same request measured in the same run (the ratio is what the best-of-attempts,
orientation smoothing and checks cost on top of OMPL). Runs: the first two runs of seed 0, one after the
other in this process (rotation envelopes and the path prepared once, outside the timing), as runs per minute
and simulated seconds per wall second, and the first run again on the numpy reference mechanics; then
`tandem trials --n 20 --jobs 2` as a user runs it.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from bench.reference import reference_mechanics
from geometry.part import PartGeometry
from planner.path_planning import PlannerName, _solve, correction_footprint, plan_path, translation_axes
from planner.workspace import WorkspaceChecker
from tandem.config.scenario_file import load_scenario
from tandem.config.shipped import SHIPPED_DIR
from tandem.lockstep.trials import run_task
from tandem.task.model import prepare_task

REPO = Path(__file__).resolve().parents[1]
ASSEMBLY = SHIPPED_DIR / "assembly.toml"


def planning(seeds: int = 20) -> dict[str, float]:
    """Median and max planning time over `seeds` seeds, and the bare-OMPL baseline."""
    scenario = load_scenario(ASSEMBLY)
    times = []
    for seed in range(seeds):
        started = time.perf_counter()
        plan_path(scenario, seed)
        times.append(time.perf_counter() - started)
    task = scenario.task
    assert task is not None
    assert scenario.workspace is not None
    part = PartGeometry.from_spec(scenario.part)
    step = scenario.planning.check_step_m
    checker = WorkspaceChecker(scenario.workspace, inflate_m=0.5 * step)
    footprint = correction_footprint(scenario, part)
    bare = []
    for seed in range(seeds):
        started = time.perf_counter()
        _solve(
            PlannerName.RRTCONNECT,
            seed * 1000,
            task.start,
            task.staging,
            10.0,
            checker,
            footprint,
            step,
            scenario,
            translation_axes(scenario),
            False,
        )
        bare.append(time.perf_counter() - started)
    median, bare_median = statistics.median(times), statistics.median(bare)
    return {
        "plan_median_s": median,
        "plan_max_s": max(times),
        "plan_bare_rrtconnect_median_s": bare_median,
        "plan_vs_bare_ratio": median / bare_median,
    }


def runs(n: int = 2, reference: bool = False) -> dict[str, float]:
    """Whole runs of the assembly task per wall minute in this process, and their simulated-time speed.

    With `reference`, on the numpy reference mechanics (`bench.reference`).
    """
    scenario = load_scenario(ASSEMBLY, reference_mechanics() if reference else ())
    model = prepare_task(scenario, 0)
    started = time.perf_counter()
    sim = 0.0
    for k in range(n):
        sim += run_task(scenario, model, 0, k).sim_time_s
    wall = time.perf_counter() - started
    tag = "_numpy_mechanics" if reference else ""
    return {f"trials_per_min{tag}": 60.0 * n / wall, f"trials_sim_speed{tag}_x": sim / wall}


def trials_command(n: int = 20) -> dict[str, float]:
    """`tandem trials assembly --n N --jobs 2` as a user runs it: runs per minute of its wall time
    (start-up, the path and rotation envelopes prepared in each process, both cores)."""
    args = ["trials", str(ASSEMBLY), "--n", str(n), "--seed", "0", "--jobs", "2", "--json"]
    started = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "tandem.cli", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=True,
    )
    wall = time.perf_counter() - started
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    return {"trials_cmd_per_min": 60.0 * n / wall, "trials_cmd_success_rate": float(summary["success_rate"])}


def run() -> dict[str, Any]:
    """All figures of this benchmark."""
    figures: dict[str, Any] = {**planning(), **runs(), **runs(n=1, reference=True), **trials_command()}
    figures["trials_ratio"] = figures["trials_per_min"] / figures["trials_per_min_numpy_mechanics"]
    print(
        f"task: planning median {figures['plan_median_s']:.2f} s (max {figures['plan_max_s']:.2f} s) over 20 seeds, "
        f"{figures['plan_vs_bare_ratio']:.1f}x one bare RRTConnect solve "
        f"({figures['plan_bare_rrtconnect_median_s']:.3f} s); {figures['trials_per_min']:.2f} whole runs per minute "
        f"in one process ({figures['trials_sim_speed_x']:.0f}x real time; "
        f"{figures['trials_per_min_numpy_mechanics']:.2f} on the numpy mechanics, {figures['trials_ratio']:.1f}x); "
        f"`tandem trials --n 20 --jobs 2`: {figures['trials_cmd_per_min']:.1f} runs per minute, "
        f"success {figures['trials_cmd_success_rate']:.0%}"
    )
    return figures


if __name__ == "__main__":
    print(json.dumps(run()))
