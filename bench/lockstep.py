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

from bench.reference import reference_mechanics
from tandem.config.scenario_file import load_scenario
from tandem.config.shipped import SHIPPED_DIR
from tandem.lockstep.simulation import run_trial

REPO = Path(__file__).resolve().parents[1]


def sim_speed(repeats: int = 5, reference: bool = False) -> dict[str, float]:
    """Simulated over wall time of one +X rollout at d = 1 m, and the trial's simulated duration.

    With `reference`, on the numpy reference mechanics (`bench.reference`); the trial must come out the same.
    """
    scenario = load_scenario(SHIPPED_DIR / "l_shape.toml", reference_mechanics() if reference else ())
    best = math.inf
    sim_s = 0.0
    final = None
    for _ in range(repeats):
        started = time.perf_counter()
        result = run_trial(scenario, "x+", 1.0, seed=0, trial=0, box=None)
        best = min(best, time.perf_counter() - started)
        sim_s = result.sim_time_s
        final = result.to_json()
    if reference:
        return {"sim_speed_numpy_mechanics_x": sim_s / best, "_final": final}  # type: ignore[dict-item]
    return {"sim_speed_x": sim_s / best, "lockstep_trial_sim_s": sim_s, "_final": final}  # type: ignore[dict-item]


def run() -> dict[str, Any]:
    """All figures of this benchmark."""
    ours = sim_speed()
    theirs = sim_speed(repeats=2, reference=True)
    if ours.pop("_final") != theirs.pop("_final"):
        msg = "the lockstep trial differs between the compiled and the numpy reference mechanics"
        raise AssertionError(msg)
    figures: dict[str, Any] = {**ours, **theirs}
    figures["sim_speed_ratio"] = figures["sim_speed_x"] / figures["sim_speed_numpy_mechanics_x"]
    print(
        f"lockstep: one +X push of 1 m ({figures['lockstep_trial_sim_s']:.1f} s simulated) at "
        f"{figures['sim_speed_x']:.0f}x real time through the full stack "
        f"({figures['sim_speed_numpy_mechanics_x']:.0f}x on the numpy mechanics: {figures['sim_speed_ratio']:.1f}x; "
        "same trial)"
    )
    return figures


if __name__ == "__main__":
    print(json.dumps(run()))
