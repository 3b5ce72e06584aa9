"""Lockstep simulation speed: simulated seconds per wall second of one closed-loop +X push of 1 m.

The whole stack runs in one process: simulated tracker (100 Hz) → estimator → follower (25 Hz) → bases →
quasi-static mechanics. Best of five runs of the same trial: the host of this virtual machine takes its CPUs
away for 5–100 ms about 100 times a minute (`platform_stalls_per_min` of the runtime bench), up to 9 % of a
second.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

from tandem.lockstep import run_trial
from tandem.scenario_file import load_scenario

REPO = Path(__file__).resolve().parents[1]


def sim_speed(repeats: int = 5) -> dict[str, float]:
    """Simulated over wall time of one +X rollout at d = 1 m, and the trial's simulated duration."""
    scenario = load_scenario(REPO / "scenarios" / "l_shape.toml")
    best = math.inf
    sim_s = 0.0
    for _ in range(repeats):
        started = time.perf_counter()
        result = run_trial(scenario, "x+", 1.0, seed=0, trial=0, box=None)
        best = min(best, time.perf_counter() - started)
        sim_s = result.sim_time_s
    return {"sim_speed_x": sim_s / best, "lockstep_trial_sim_s": sim_s}


def run() -> dict[str, Any]:
    """All figures of this benchmark."""
    figures: dict[str, Any] = dict(sim_speed())
    print(
        f"lockstep: one +X push of 1 m ({figures['lockstep_trial_sim_s']:.1f} s simulated) at "
        f"{figures['sim_speed_x']:.0f}x real time through the full stack"
    )
    return figures


if __name__ == "__main__":
    print(json.dumps(run()))
