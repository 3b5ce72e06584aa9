"""Contact-solver throughput and the wall time of a full `verify`, compiled against the numpy reference.

The product solves with the compiled solver (`compiled_solver`); the numpy solver (`contact_solver`) is its
reference, measured here in the same run on the same inputs after asserting identical solution sets: one
problem per call, batches (the compiled batch runs on numba's threads, one per core), the cold compile and the
cached start, and `tandem verify` of all six primitives at 1000 samples (d = 1 m for translations, 0.5 m for
rotations) as a user runs it, once as shipped and once on the numpy reference mechanics (`bench.reference`).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numba
import numpy as np

from bench.reference import reference_mechanics
from geometry.part import PartGeometry
from sim_backend.mechanics.compiled_solver import solve_contacts
from sim_backend.mechanics.contact_solver_reference import solve_contacts_reference
from tandem.config.scenario_file import load_scenario
from tandem.config.shipped import SHIPPED_DIR
from tests.contact_samples import random_problems, stack_problems

REPO = Path(__file__).resolve().parents[1]


def _best_of(repeats: int, work: Callable[[], object]) -> float:
    """Shortest wall time of `repeats` runs [s]: the least disturbed by other load on a shared machine."""
    best = math.inf
    for _ in range(repeats):
        started = time.perf_counter()
        work()
        best = min(best, time.perf_counter() - started)
    return best


def solver_rates(problems: int = 2048, scalar_problems: int = 128, repeats: int = 5) -> dict[str, float]:
    """Solves per second of the batched path (all at once) and the scalar path (one problem per call).

    Both paths solve the same problems and must find identical solution sets.
    """
    scenario = load_scenario(SHIPPED_DIR / "l_shape.toml")
    part = PartGeometry.from_spec(scenario.part)
    singles = random_problems(scenario, part, problems, seed=2024, velocity_error_m_s=0.01)
    batch = stack_problems(singles)
    together = solve_contacts_reference(batch)
    alone = [solve_contacts_reference(p) for p in singles[:scalar_problems]]
    for b, one in enumerate(alone):
        if not np.array_equal(one.distinct[0], together.distinct[b]):
            msg = f"problem {b}: batched and scalar paths found different solution sets"
            raise AssertionError(msg)
        diff = np.abs(one.twist[0][one.distinct[0]] - together.twist[b][together.distinct[b]])
        if diff.size and float(diff.max()) > 1e-12:
            msg = f"problem {b}: batched and scalar twists differ by {float(diff.max()):.3g} m/s"
            raise AssertionError(msg)
    batched = problems / _best_of(repeats, lambda: solve_contacts_reference(batch))
    scalar = scalar_problems / _best_of(
        repeats, lambda: [solve_contacts_reference(p) for p in singles[:scalar_problems]]
    )
    return {"batched_solves_per_s": batched, "scalar_solves_per_s": scalar, "batched_ratio": batched / scalar}


def compiled_rates(problems: int = 2048, scalar_problems: int = 256, repeats: int = 5) -> dict[str, float]:
    """Solves per second of the compiled solver, one problem per call (warm), against numpy's one-problem path.

    Both are measured here on the same problems, after asserting identical solution sets and twists.
    """
    scenario = load_scenario(SHIPPED_DIR / "l_shape.toml")
    part = PartGeometry.from_spec(scenario.part)
    singles = random_problems(scenario, part, problems, seed=2024, velocity_error_m_s=0.01)
    for b, p in enumerate(singles[:scalar_problems]):
        ref, got = solve_contacts_reference(p), solve_contacts(p)
        same = np.array_equal(ref.distinct, got.distinct) and np.array_equal(ref.truncated, got.truncated)
        if not same or not np.allclose(got.twist, ref.twist, rtol=1e-12, atol=0.0):
            msg = f"problem {b}: compiled and numpy solvers found different solutions"
            raise AssertionError(msg)
    compiled = problems / _best_of(repeats, lambda: [solve_contacts(p) for p in singles])
    scalar = scalar_problems / _best_of(
        repeats, lambda: [solve_contacts_reference(p) for p in singles[:scalar_problems]]
    )
    return {
        "compiled_solves_per_s": compiled,
        "compiled_ratio": compiled / scalar,
        "compiled_numpy_scalar_per_s": scalar,
    }


def compiled_batch_rates(problems: int = 4096, repeats: int = 9) -> dict[str, float]:
    """Step-solves per second of the compiled solver on one batch (numba threads), against numpy's batch."""
    scenario = load_scenario(SHIPPED_DIR / "l_shape.toml")
    part = PartGeometry.from_spec(scenario.part)
    batch = stack_problems(random_problems(scenario, part, problems, seed=2025, velocity_error_m_s=0.01))
    ref, got = solve_contacts_reference(batch), solve_contacts(batch)
    if not (np.array_equal(ref.distinct, got.distinct) and np.array_equal(ref.twist, got.twist)):
        msg = "compiled and numpy batches found different solutions"
        raise AssertionError(msg)
    compiled = problems / _best_of(repeats, lambda: solve_contacts(batch))
    numpy_batched = problems / _best_of(max(2, repeats // 2), lambda: solve_contacts_reference(batch))
    return {
        "compiled_batched_solves_per_s": compiled,
        "compiled_batched_ratio": compiled / numpy_batched,
        "compiled_threads": float(numba.get_num_threads()),
    }


def compile_seconds() -> dict[str, float]:
    """First solve (one problem, then a batch of 256) in a fresh interpreter: with an empty numba cache (the
    cold compile a clean clone pays once) and again with the cache that run left (every later process)."""
    code = (
        "import time\n"
        "from bench.mechanics import random_problems, load_scenario, PartGeometry, stack_problems\n"
        "sc = load_scenario('l_shape')\n"
        "ps = random_problems(sc, PartGeometry.from_spec(sc.part), 256, seed=1, velocity_error_m_s=0.01)\n"
        "t = time.perf_counter()\n"
        "from sim_backend.mechanics.compiled_solver import solve_contacts\n"
        "solve_contacts(ps[0])\n"
        "solve_contacts(stack_problems(ps))\n"
        "print(time.perf_counter() - t)\n"
    )
    out = []
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for _ in range(2):
            proc = subprocess.run(
                [sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, check=True
            )
            out.append(float(proc.stdout.strip().splitlines()[-1]))
    return {"compile_s": out[0], "compiled_cached_start_s": out[1]}


def verify_all_seconds(samples: int = 1000, reference: bool = False) -> tuple[float, dict[str, Any]]:
    """Wall time and JSON of `tandem verify` on every primitive at `samples` samples, as a user runs it.

    With `reference`, the same command on the numpy reference mechanics (`bench.reference`).
    """
    args = ["verify", "--samples", str(samples), "--seed", "0", "--json"]
    overrides = [w for o in reference_mechanics() for w in ("--set", o)] if reference else []
    cmd = [sys.executable, "-m", "tandem.cli", *args, *overrides]
    started = time.perf_counter()
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - started
    return wall, json.loads(proc.stdout.strip().splitlines()[-1])


def _without_wall(figures: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in figures.items() if k != "wall_s"}


def run() -> dict[str, Any]:
    """All figures of this benchmark."""
    figures: dict[str, Any] = dict(solver_rates())
    print(
        f"contact solver: batched {figures['batched_solves_per_s']:.0f}/s, one at a time "
        f"{figures['scalar_solves_per_s']:.0f}/s, ratio {figures['batched_ratio']:.1f}x (identical solution sets)"
    )
    figures.update(compiled_rates())
    figures.update(compile_seconds())
    print(
        f"compiled solver: {figures['compiled_solves_per_s']:.0f}/s one problem per call, "
        f"{figures['compiled_ratio']:.0f}x numpy's one-problem path; cold compile {figures['compile_s']:.1f} s, "
        f"cached start {figures['compiled_cached_start_s']:.2f} s"
    )
    figures.update(compiled_batch_rates())
    print(
        f"compiled solver, one batch on {figures['compiled_threads']:.0f} threads: "
        f"{figures['compiled_batched_solves_per_s']:.0f} step-solves/s, "
        f"{figures['compiled_batched_ratio']:.1f}x numpy's batch"
    )
    figures["verify_all_s"], ours = verify_all_seconds()
    figures["verify_all_numpy_s"], theirs = verify_all_seconds(reference=True)
    if _without_wall(ours) != _without_wall(theirs):
        msg = "verify with the compiled solver and with the numpy reference gave different JSON"
        raise AssertionError(msg)
    figures["verify_all_ratio"] = figures["verify_all_numpy_s"] / figures["verify_all_s"]
    print(
        f"verify of all six primitives at 1000 samples: {figures['verify_all_s']:.1f} s "
        f"(numpy reference {figures['verify_all_numpy_s']:.1f} s, {figures['verify_all_ratio']:.1f}x; same JSON)"
    )
    return figures


if __name__ == "__main__":
    print(json.dumps(run()))
