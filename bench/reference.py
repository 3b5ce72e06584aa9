"""The numpy reference mechanics, chosen by argument for a baseline measured in the same benchmark run.

The product runs compiled kernels (the contact solver, the contact geometry and problem assembly, the rollout's
Φ check); their numpy forms stay in the repository as references, bit for bit the same results. A scenario's
`[mechanics] implementation = "reference"` runs them instead (`sim_backend.mechanics.stepper.REFERENCE`,
`planner.phi_check.phi_violations_reference`): a benchmark passes `reference_mechanics()` as overrides to
`load_scenario`, or as `--set` to a `tandem` command, and times the same work both ways. What it does not
undo: the scalar rewrites of the estimator, tracker and controller paths, the cached at-rest solution and the
clearance watch (their old forms are gone), and the stepper's continuity choice (compiled, microseconds a
step). The ratios it gives are therefore the compiled mechanics' share of the speed-up, a lower bound on the
speed-up against the tree before this work.
"""

from __future__ import annotations


def reference_mechanics() -> tuple[str, ...]:
    """The scenario overrides that run the numpy reference mechanics."""
    return ('mechanics.implementation="reference"',)
