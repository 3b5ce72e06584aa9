"""Quasi-static contact mechanics of a part pushed by two disks (paper Eqs. 2–7): pure, deterministic, batched."""
