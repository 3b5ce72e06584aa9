"""Lockstep against runtime: the task's success rate in the one-process trials and through the whole runtime.

For `t_shape_synth` and `assembly_synth` (seed 0): `tandem trials --n N` in lockstep, and `tandem trials
--cell runtime --n M --speed 40` (router, daemons, ptys, emulated bases, one run per two cores), side by side,
with the lockstep rate's 95 % Wilson interval: the runtime's rate should lie inside it. Run counts are small
so that `make bench` stays affordable; `TANDEM_BENCH_SUCCESS_RUNS=lockstep,runtime` sets them.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ("t_shape_synth", "assembly_synth")
RUNTIME_SPEED = 40.0


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The 95 % Wilson score interval of a success rate."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def _trials(scenario: str, n: int, cell: str) -> tuple[int, float]:
    args = [str(ROOT / ".venv" / "bin" / "tandem"), "trials", scenario, "--n", str(n), "--cell", cell, "--json"]
    if cell == "runtime":
        args += ["--speed", str(RUNTIME_SPEED)]
    started = time.perf_counter()
    proc = subprocess.run(args, capture_output=True, text=True, check=True, cwd=ROOT)
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    return int(summary["successes"]), time.perf_counter() - started


def run() -> dict[str, Any]:
    """All figures of this benchmark."""
    counts = os.environ.get("TANDEM_BENCH_SUCCESS_RUNS", "10,4").split(",")
    n_lock, n_run = int(counts[0]), int(counts[1])
    figures: dict[str, Any] = {}
    for name in SCENARIOS:
        lock, lock_wall = _trials(name, n_lock, "lockstep")
        run_ok, run_wall = _trials(name, n_run, "runtime")
        lo, hi = wilson(lock, n_lock)
        key = name.removesuffix("_synth")
        figures[f"success_lockstep_{key}"] = lock / n_lock
        figures[f"success_runtime_{key}"] = run_ok / n_run
        figures[f"success_runtime_within_lockstep_95_{key}"] = lo <= run_ok / n_run <= hi
        print(
            f"success {name}: lockstep {lock}/{n_lock} (95 % {lo:.0%}-{hi:.0%}, {lock_wall:.0f} s), "
            f"runtime at --speed {RUNTIME_SPEED:g} {run_ok}/{n_run} ({run_wall:.0f} s)",
            file=sys.stdout,
        )
    return figures


if __name__ == "__main__":
    print(json.dumps(run()))
