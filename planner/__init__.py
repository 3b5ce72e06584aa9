"""Robust primitives (Table I), reachable-set bounds, the Monte Carlo robustness check, OMPL path planning, the
primitive path tracker, rotation envelopes and the synthesis of primitives for any part."""
