"""Compile every numba kernel of the product once, into numba's on-disk cache (`make setup` runs this).

The compiled mechanics (`sim_backend.mechanics.compiled_*`) are cached next to their sources after their first
call; a clean clone would otherwise pay the cold compile in whichever processes call them first — in `make
test`, in every test worker at once. Running the code paths the product runs (a batched Monte Carlo rollout,
one simulated world stepping under closed-loop control) compiles each kernel for the argument types it sees.
"""

from __future__ import annotations

import sys
import time

from messages.scenario import Scenario
from tandem.compute.process_settings import configure_process
from tandem.config.shipped import SHIPPED_DIR


def load_world_kernels(scenario: Scenario) -> None:
    """Compile or load the kernels one simulated world calls (a short closed-loop push in a world of its own)."""
    from tandem.lockstep.simulation import run_trial

    run_trial(scenario, "x+", 0.02, seed=0, trial=0, box=None)


def main() -> int:
    """Compile (or load) every kernel; prints how long that took."""
    for note in configure_process():
        print(f"tandem: {note}", file=sys.stderr)
    started = time.perf_counter()
    from planner.robustness import verify_primitive
    from tandem.config.scenario_file import load_scenario

    scenario = load_scenario(SHIPPED_DIR / "l_shape.toml")
    verify_primitive(scenario, "x+", 128, seed=0, distance_m=0.02)  # a batch: the threaded kernels
    load_world_kernels(scenario)  # one world: the single-problem kernels
    print(f"numba kernels compiled or loaded from the cache in {time.perf_counter() - started:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
