"""A calibrated cell's residuals widen the uncertainty set a robustness proof holds for, and say which bound."""

from __future__ import annotations

import math

import pytest

from planner.uncertainty import measured_errors
from tandem.config.scenario_file import load_scenario
from tandem.config.shipped import resolve_scenario


def test_residuals_within_the_bounds_change_nothing() -> None:
    sc = load_scenario(
        resolve_scenario("l_shape"),
        ("calibration.r1.residual_m=0.005", "calibration.r1.residual_deg=0.7", "calibration.r1.scale_sigma=0.005"),
    )
    errors, notes = measured_errors(sc)
    assert errors == sc.errors
    assert notes == []


def test_larger_residuals_widen_each_bound_and_name_it() -> None:
    sc = load_scenario(
        resolve_scenario("l_shape"),
        (
            "calibration.r2.residual_m=0.01",
            "calibration.r2.residual_deg=2",
            "calibration.r2.scale_sigma=0.01",
            "calibration.r1.residual_m=0.008",
        ),
    )
    errors, notes = measured_errors(sc)
    assert errors.E_t_m == pytest.approx(0.03)  # 3 x 10 mm, over the scenario's 20 mm (r1's 24 mm is less)
    assert errors.E_theta_rad == pytest.approx(math.radians(6.0))
    assert errors.E_v_m_s == pytest.approx(3 * 0.01 * sc.base.wheel_speed_max_m_s)
    assert errors.E_d_m == sc.errors.E_d_m
    widened_t = "errors.E_t_m: widened from 20.0 to 30.0 mm by the calibration of r2"
    assert any(n.startswith(widened_t) for n in notes), notes
    assert any(n.startswith("errors.E_theta_deg: widened from 5.0 to 6.0") for n in notes), notes
    assert not any("calibration of r1" in n for n in notes), notes  # its 24 mm is within the widened 30 mm


def test_trials_get_the_widened_bounds_as_overrides_every_process_loads(capsys: pytest.CaptureFixture[str]) -> None:
    from tandem.cli.options import measured_overrides

    calibrated = ("calibration.r2.residual_m=0.01", "calibration.r2.residual_deg=2", "calibration.r2.scale_sigma=0.01")
    path = resolve_scenario("l_shape")
    sc = load_scenario(path, calibrated)
    extra = measured_overrides(sc)
    assert [o.split("=")[0] for o in extra] == ["errors.E_t_m", "errors.E_theta_deg", "errors.E_v_m_s"]
    assert "errors.E_t_m: widened from 20.0 to 30.0 mm" in capsys.readouterr().err
    widened = load_scenario(path, (*calibrated, *extra))
    want = measured_errors(sc)[0]
    assert widened.errors.E_t_m == want.E_t_m
    assert widened.errors.E_v_m_s == want.E_v_m_s
    assert widened.errors.E_theta_rad == pytest.approx(want.E_theta_rad, rel=1e-12)  # through degrees and back
    assert measured_overrides(widened) == []  # the widened scenario is the cell as measured: nothing more to widen
