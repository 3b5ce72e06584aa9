"""A second opinion on the primitives: each one pushed in MuJoCo (rigid-body dynamics with inertia) beside the
quasi-static rollout of `planner.rollout`, and the two outcomes compared (docs/crosscheck.md).

`mjcf` writes the MuJoCo model (no MuJoCo needed), `engine` runs it (imports `mujoco`, the `mujoco` extra) and
`compare` rolls both engines out and compares them. Nothing here imports `mujoco` at import time but `engine`.
"""
