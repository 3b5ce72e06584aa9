"""ClearanceWatch gives the full shapely check's answer at every step of real and adversarial trajectories."""

from __future__ import annotations

import math

import numpy as np

from geometry.part import PartGeometry
from messages.scenario import Scenario
from planner.workspace import ClearanceWatch, Footprint, WorkspaceChecker
from tandem.config.scenario_file import load_scenario
from tandem.config.shipped import SHIPPED_DIR


def test_every_answer_equals_the_full_check_along_paths_that_graze_and_cross_obstacles(part: PartGeometry) -> None:
    scenario: Scenario = load_scenario(SHIPPED_DIR / "assembly.toml")
    assert scenario.workspace is not None
    checker = WorkspaceChecker(scenario.workspace)
    bare = Footprint(part.vertices, part.circumradius_m)
    r = scenario.robot.radius_m
    watch = ClearanceWatch(checker, bare, r)
    rng = np.random.default_rng(3)
    xmin, ymin, xmax, ymax = scenario.workspace.bounds_m
    skipped = touched = 0
    for _walk in range(12):
        # Random walks of 5 mm / 0.3° steps (a simulated step) from random starts: they wander into obstacles.
        x, y, th = rng.uniform(xmin, xmax), rng.uniform(ymin, ymax), rng.uniform(-math.pi, math.pi)
        robots = [(x + 0.6, y), (x - 0.6, y)]
        heading = rng.uniform(-math.pi, math.pi)
        for _ in range(400):
            heading += rng.normal(0.0, 0.1)
            x, y, th = x + 0.005 * math.cos(heading), y + 0.005 * math.sin(heading), th + rng.normal(0.0, 0.005)
            robots = [(rx + 0.005 * math.cos(heading), ry + 0.005 * math.sin(heading)) for rx, ry in robots]
            before = watch._part
            part_ok, robots_ok = watch.check((x, y, th), robots)
            want_part = bool(checker.footprint_free(bare, np.array([(x, y, th)]))[0])
            want_robots = [bool(v) for v in checker.disks_free(np.array(robots), r)]
            assert part_ok == want_part
            assert robots_ok == want_robots
            skipped += before is not None and watch._part is before
            touched += not (want_part and all(want_robots))
    assert skipped > 1000  # the full check was mostly skipped
    assert touched > 10  # and the walks did hit things
