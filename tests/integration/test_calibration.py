"""`tandem calibrate`'s fit recovers a simulated base's errors from one drive of the pattern (10 seeds), and the
control, given the fit, follows its schedules closer than without it."""

from __future__ import annotations

import dataclasses
import math

import pytest

from estimator.base_calibration import calibration_pattern, calibration_spec, fit_base
from messages.scenario import Scenario
from tandem.config.scenario_file import load_scenario
from tandem.config.shipped import resolve_scenario
from tandem.lockstep.calibration_drive import drive_pattern
from tandem.lockstep.tracking_check import tracking_error

ERRORS = (
    "sim_cell.wheel_scale_max=0.03",
    "sim_cell.wheel_base_error_max=0.05",
    "sim_cell.marker_offset_max_m=0.04",
    "sim_cell.marker_heading_max_deg=3",
    "sim_cell.latency_max_s=0.06",
    "sim_cell.jitter_s=0.01",
)

# Stated tolerances (docs/calibration.md): what the base's own velocity error (E_v = 1 cm/s) and the tracker's
# noise leave of the 96 s drive. Over 20 seeds the worst errors were 0.53 %, 1.3 mm, 1.6 mm, 0.69° and 0.9 ms.
TOLERANCE = {
    "left_scale": 0.01,
    "right_scale": 0.01,
    "wheel_base_m": 0.003,
    "marker_x_m": 0.005,
    "marker_y_m": 0.005,
    "marker_theta_rad": math.radians(1.0),
    "latency_s": 0.004,
}


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return load_scenario(resolve_scenario("assembly"), ERRORS)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(10))
def test_the_fit_recovers_each_error_within_its_tolerance(scenario: Scenario, seed: int) -> None:
    robot = scenario.robot_ids[seed % 2]
    pattern = calibration_pattern(1.0, scenario.robot.radius_m, scenario.base.wheel_base_m)
    drive = drive_pattern(scenario, robot, pattern, seed)
    fit = fit_base(drive.recording, scenario.base.wheel_base_m, scenario.base.wheel_accel_max_m_s2)
    truth = drive.truth_parameters(seed % 2)
    assert fit.converged
    off = {name: fit.value(name) - value for name, value in truth.items()}
    bad = {name: f"{err:+.4f} (tolerance {TOLERANCE[name]})" for name, err in off.items() if abs(err) > TOLERANCE[name]}
    assert not bad, bad
    # The stated uncertainty covers the error.
    assert all(abs(off[n]) <= 3.0 * fit.sigma[i] for i, n in enumerate(truth)), (off, fit.sigma)
    assert fit.residual_m < 0.01
    # The drive kept the base's disk inside the stated free area (1 m about its start).
    assert drive.farthest_m + scenario.robot.radius_m <= 1.0


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_the_calibrated_cell_follows_its_schedules_closer(scenario: Scenario, seed: int) -> None:
    pattern = calibration_pattern(1.0, scenario.robot.radius_m, scenario.base.wheel_base_m)
    calibrated = []
    for robot in scenario.robot_ids:
        fit = fit_base(
            drive_pattern(scenario, robot, pattern, seed).recording,
            scenario.base.wheel_base_m,
            scenario.base.wheel_accel_max_m_s2,
        )
        calibrated.append(calibration_spec(robot, fit))
    after = dataclasses.replace(scenario, calibration=tuple(calibrated))
    for primitive in ("x+", "theta+"):
        before_rms = tracking_error(scenario, seed, primitive).rms_m
        after_rms = tracking_error(after, seed, primitive).rms_m
        # The markers sit up to 4 cm off the axles: uncalibrated, the robots follow with the offset.
        assert sum(after_rms) < 0.8 * sum(before_rms), (primitive, before_rms, after_rms)
