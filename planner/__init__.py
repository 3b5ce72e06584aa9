"""Part geometry, robust primitives, reachable-set bounds and the Monte Carlo robustness check."""
