"""The lockstep world's bases get the wheel speeds their driver puts on the wire, as the runtime's do."""

from __future__ import annotations

import numpy as np

from executor.sequencer import plan_primitive
from geometry.part import PartGeometry
from planner.primitives import scenario_primitive
from sim_backend.tracker import SimTracker
from sim_backend.world import SimWorld
from tandem.config.scenario_file import load_scenario
from tandem.config.shipped import resolve_scenario
from tandem.lockstep.simulation import Lockstep, parking_poses


def test_every_command_is_whole_millimetres_per_second() -> None:
    sc = load_scenario(resolve_scenario("l_shape"))
    part = PartGeometry.from_spec(sc.part)
    _, prim = scenario_primitive(sc, "x+")
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence([5, 0]).spawn(3)]
    world = SimWorld(sc, part, rngs[0], (0.0, 0.0, 0.0), parking_poses(sc, part, prim, rngs[2]))
    loop = Lockstep(sc, world, SimTracker(sc.tracker, sc.errors, sc.bodies, rngs[1]))
    loop.run_for(0.5)
    t = world.t_ns
    robots = [loop.estimator.estimate(r, t) for r in sc.robot_ids]
    poses = tuple((e.x_m, e.y_m, e.theta_rad) for e in robots if e is not None)
    assert len(poses) == 2
    plan = plan_primitive(sc, part, prim, 0.2, (0.0, 0.0, 0.0), (poses[0], poses[1]), t)
    moving = 0
    for _ in range(400):
        loop.tick(plan.schedules)
        for r in world.robots:
            for v in (r.cmd_left_m_s, r.cmd_right_m_s):
                assert abs(v * 1000.0 - round(v * 1000.0)) < 1e-9, f"{v!r} m/s is not whole mm/s"
                moving += v != 0.0
    assert moving > 100, "the robots hardly moved: the test saw no commands to check"
