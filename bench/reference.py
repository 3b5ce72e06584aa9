"""The numpy reference mechanics, patched in for a baseline measured in the same benchmark run.

The product runs compiled kernels (the contact solver, the contact geometry and problem assembly, the rollout's
Φ check); their numpy forms stay in the repository as references. `numpy_mechanics()` puts those references
back where the product calls the kernels, so a benchmark can time the same work both ways in one process. What
it does not undo: the scalar rewrites of the estimator, tracker and controller paths, the cached at-rest
solution and the clearance watch (their old forms are gone), and the stepper's continuity choice (compiled,
microseconds a step). The ratios it gives are therefore the compiled mechanics' share of the speed-up, a lower
bound on the speed-up against the tree before this work.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from planner import phi_check, rollout
from sim_backend.mechanics import contact_problem, stepper
from sim_backend.mechanics.contact_solver import solve_contacts


@contextmanager
def numpy_mechanics() -> Iterator[None]:
    """Within the block, the product's mechanics runs the numpy reference implementations."""
    saved = [
        (stepper, "PRODUCTION_SOLVER", solve_contacts),
        (stepper, "contact_geometry", contact_problem.contact_geometry_reference),
        (stepper, "build_problem", contact_problem.build_problem_reference),
        (rollout, "phi_violations", phi_check.phi_violations_reference),
    ]
    before = [(module, name, getattr(module, name)) for module, name, _ in saved]
    try:
        for module, name, value in saved:
            setattr(module, name, value)
        yield
    finally:
        for module, name, value in before:
            setattr(module, name, value)


PATCH_CODE = (
    "import sys\n"
    "from bench.reference import numpy_mechanics\n"
    "from tandem.cli.main import main\n"
    "with numpy_mechanics():\n"
    "    code = main()\n"
    "sys.exit(code)\n"
)
"""`python -c PATCH_CODE ARGS…`: a `tandem` command line run on the numpy reference mechanics."""
