"""Closed-loop trials through the whole stack in lockstep simulation."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from geometry.part import PartGeometry
from messages.keys import DEFAULT_ROBOT_IDS, body_names
from messages.scenario import Scenario
from planner.bounds import reachable_box
from planner.primitives import scenario_primitive
from sim_backend.tracker import SimTracker
from sim_backend.world import SimWorld
from tandem.config.scenario_file import load_scenario
from tandem.config.shipped import SHIPPED_DIR
from tandem.lockstep.simulation import run_trial
from tests.conftest import REPO, SCENARIO

BODIES = body_names(DEFAULT_ROBOT_IDS)


def test_a_push_lands_inside_its_bounds_with_both_contacts_held(scenario: Scenario, part: PartGeometry) -> None:
    _, prim = scenario_primitive(scenario, "x+")
    box = reachable_box(scenario, part, prim, 0.5)
    r = run_trial(scenario, "x+", 0.5, seed=2, trial=0, box=box)
    assert r.inside is True
    assert r.contacts_held
    # The robots travel d after contact; tracking and sensing errors stay within the corrected Eq. 13.
    assert r.final[0] == pytest.approx(0.5, abs=0.03)
    assert r.no_solution_steps == 0
    assert r.max_force_N < scenario.phi.t_max_N


def test_the_same_seed_gives_the_same_trial_bit_for_bit(scenario: Scenario) -> None:
    a = run_trial(scenario, "y-", 0.2, seed=5, trial=1, box=None)
    b = run_trial(scenario, "y-", 0.2, seed=5, trial=1, box=None)
    c = run_trial(scenario, "y-", 0.2, seed=5, trial=2, box=None)
    assert a.to_json() == b.to_json()
    assert np.array_equal(a.path, b.path)
    assert c.final != a.final


def test_rollout_json_is_identical_across_runs_and_parallelism() -> None:
    def rollout(*extra: str) -> dict[str, object]:
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "tandem.cli",
                "rollout",
                "x+",
                "--distance",
                "0.2",
                "--trials",
                "2",
                "--seed",
                "4",
                "--json",
                *extra,
            ],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=600,
            check=True,
        )
        out: dict[str, object] = json.loads(proc.stdout.strip().splitlines()[-1])
        out.pop("wall_s")
        return out

    assert rollout("--jobs", "1") == rollout("--jobs", "2")


def test_a_silent_tracker_stops_the_robots() -> None:
    """With the tracker losing almost every frame, poses go stale: the bases are stopped, and say so."""
    s = load_scenario(SCENARIO, ("tracker.dropout_probability=0.99", "control.stale_after_s=0.05"))
    r = run_trial(s, "x+", 0.3, seed=1, trial=0, box=None)
    assert r.events.get("stale", 0) > 0
    assert math.hypot(r.final[0], r.final[1]) < 0.25  # the push did not happen as planned


def test_tracker_errors_stay_within_the_sensing_bounds(scenario: Scenario) -> None:
    tracker = SimTracker(scenario.tracker, scenario.errors, BODIES, np.random.default_rng(3))
    truth = {"part": (0.1, 0.2, 0.3), "r1": (1.0, 0.0, 0.0), "r2": (-1.0, 0.5, 2.0)}
    worst_p, worst_a = 0.0, 0.0
    for k in range(2000):
        frame = tracker.capture(k * 10_000_000, truth)
        for body in frame.bodies:
            x, y, th = truth[body.name]
            worst_p = max(worst_p, math.hypot(body.x_m - x, body.y_m - y))
            worst_a = max(worst_a, abs(body.theta_rad - th))
    assert worst_p <= scenario.errors.E_t_m + 1e-12
    assert worst_a <= scenario.errors.E_theta_rad + 1e-12
    assert worst_p > 0.5 * scenario.errors.E_t_m  # the bias is real, not zero


def test_world_bases_respect_wheel_and_acceleration_limits(scenario: Scenario, part: PartGeometry) -> None:
    world = SimWorld(scenario, part, np.random.default_rng(0), (0.0, 0.0, 0.0), ((2.0, 0.0, 0.0), (-2.0, 0.0, 0.0)))
    world.command(0, 9.0, 9.0)
    assert world.wheel_clips == 1
    for _ in range(10):
        world.solve(0.04)
        world.advance(0.04)
    r = world.robots[0]
    lim, acc = scenario.base.wheel_speed_max_m_s, scenario.base.wheel_accel_max_m_s2
    assert r.left_m_s == pytest.approx(min(lim, acc * 0.4))
    assert world.part_pose == (0.0, 0.0, 0.0)  # far robots never touch the part


def test_the_reference_mechanics_chosen_by_the_scenario_give_the_same_trial_bit_for_bit() -> None:
    """Issue 21: the implementation is an argument (`[mechanics] implementation`), not a patched module."""
    compiled = load_scenario(SHIPPED_DIR / "l_shape.toml")
    reference = load_scenario(SHIPPED_DIR / "l_shape.toml", ('mechanics.implementation="reference"',))
    assert reference.mechanics.implementation == "reference"
    a = run_trial(compiled, "x+", 0.15, seed=0, trial=0, box=None).to_json()
    b = run_trial(reference, "x+", 0.15, seed=0, trial=0, box=None).to_json()
    assert a == b
