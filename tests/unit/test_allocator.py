"""Large solver batches reuse the previous call's memory instead of page-faulting fresh pages in (glibc)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tandem.compute.allocator import user_tuned_malloc

REPO = Path(__file__).resolve().parents[2]
_FAULTS_PER_SOLVE = """
import resource
from pathlib import Path
from geometry.part import PartGeometry
from tests.contact_samples import random_problems, stack_problems
from sim_backend.mechanics.compiled_solver import solve_contacts
from tandem.compute.process_settings import configure_process
from tandem.config.scenario_file import load_scenario
configure_process()  # what every tandem command does first
scenario = load_scenario("l_shape")
part = PartGeometry.from_spec(scenario.part)
batch = stack_problems(random_problems(scenario, part, 2048, seed=7, velocity_error_m_s=0.01))
solve_contacts(batch)
solve_contacts(batch)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(3):
    solve_contacts(batch)
print((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 3)
"""


def _faults_per_solve(extra_env: dict[str, str]) -> float:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_") and k != "GLIBC_TUNABLES"}
    env.update(extra_env)
    done = subprocess.run(
        [sys.executable, "-c", _FAULTS_PER_SOLVE], cwd=REPO, env=env, capture_output=True, text=True, check=True
    )
    return float(done.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc thresholds")
def test_a_repeated_large_batch_reuses_its_memory_unless_the_user_tuned_malloc() -> None:
    # 2048 problems return ~10 MB of arrays: fresh pages would be ~2400 minor faults per call (measured).
    ours = _faults_per_solve({})
    theirs = _faults_per_solve({"GLIBC_TUNABLES": "glibc.malloc.trim_threshold=4096"})
    assert ours < 200, f"{ours:.0f} page faults per solve: the freed outputs went back to the kernel"
    assert theirs > 1000, f"{theirs:.0f} page faults per solve: the user's malloc tuning was overridden"


def test_the_users_own_malloc_tuning_is_recognised() -> None:
    assert user_tuned_malloc({"GLIBC_TUNABLES": "glibc.malloc.trim_threshold=1"})
    assert user_tuned_malloc({"MALLOC_TRIM_THRESHOLD_": "1"})
    assert not user_tuned_malloc({"GLIBC_TUNABLES": "glibc.pthread.rseq=0"})
    assert not user_tuned_malloc({})
