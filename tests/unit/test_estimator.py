"""Body filters: unwrapping, outliers, staleness, velocity, window sensing."""

from __future__ import annotations

import math

import pytest

from estimator.body_filter import BodyFilter, FilterLimits
from estimator.cell_estimator import CellEstimator
from geometry.units import NS

LIMITS = FilterLimits(
    max_speed_m_s=1.0, max_spin_rad_s=4.0, position_noise_m=0.02, angle_noise_rad=0.087, stale_after_s=0.2
)


def test_angles_are_unwrapped_across_pi() -> None:
    f = BodyFilter("part", LIMITS)
    t = 0
    for k in range(40):
        th = math.remainder(3.0 + 0.05 * k, 2 * math.pi)  # crosses +π
        assert f.update(t, 0.0, 0.0, th) is None
        t += NS // 100
    est = f.estimate(t)
    assert est is not None
    assert est.theta_rad == pytest.approx(3.0 + 0.05 * 39, abs=1e-12)
    assert est.omega_rad_s == pytest.approx(5.0, rel=1e-9)  # 0.05 rad per 10 ms


def test_a_sample_implying_an_impossible_jump_is_rejected() -> None:
    f = BodyFilter("r1", LIMITS)
    f.update(0, 0.0, 0.0, 0.0)
    ev = f.update(NS // 100, 0.5, 0.0, 0.0)  # 50 cm in 10 ms
    assert ev is not None
    assert ev.kind == "outlier"
    assert f.outliers == 1
    est = f.estimate(NS // 100)
    assert est is not None
    assert est.x_m == 0.0


def test_a_consistent_run_of_outliers_is_a_real_move() -> None:
    f = BodyFilter("r1", LIMITS)
    f.update(0, 0.0, 0.0, 0.0)
    kinds = [f.update(k * NS // 100, 1.0, 1.0, 0.0) for k in range(1, 7)]
    assert [e.kind if e else None for e in kinds][:5] == ["outlier"] * 4 + ["reacquired"]
    est = f.estimate(6 * NS // 100)
    assert est is not None
    assert est.x_m == 1.0


def test_estimates_go_stale() -> None:
    f = BodyFilter("r2", LIMITS)
    f.update(0, 1.0, 2.0, 0.0)
    fresh = f.estimate(NS // 10)
    old = f.estimate(NS // 2)
    assert fresh is not None
    assert not fresh.stale
    assert old is not None
    assert old.stale
    assert old.age_s == pytest.approx(0.5)


def test_sense_averages_the_window_and_velocity_is_fitted() -> None:
    f = BodyFilter("part", LIMITS)
    for k in range(100):
        jitter = 0.004 * (1 if k % 2 else -1)
        f.update(k * NS // 100, 0.02 * k / 100 + jitter, 0.5, 0.1)
    sensed = f.sense(99 * NS // 100, 0.5)
    assert sensed is not None
    assert sensed.samples == 50
    # The mean of ±4 mm jitter over an even count cancels; the drift's mean is its midpoint.
    assert sensed.x_m == pytest.approx(0.02 * 74.5 / 100, abs=1e-12)
    assert sensed.vx_m_s == pytest.approx(0.02, abs=0.02)
    assert f.sense(99 * NS // 100, 0.001) is not None
    assert f.sense(-NS, 0.5) is None


def test_a_calibrated_marker_is_taken_back_to_the_bodys_frame() -> None:
    marker = (0.03, -0.02, math.radians(4.0))
    body = (1.0, 2.0, 0.5)
    c, s = math.cos(body[2]), math.sin(body[2])
    seen = (body[0] + c * 0.03 + s * 0.02, body[1] + s * 0.03 - c * 0.02, body[2] + marker[2])
    est = CellEstimator(("r1", "part"), LIMITS, {"r1": marker})
    est.update_samples(0, [("r1", *seen), ("part", *seen)])
    r1, part = est.newest_pose("r1", 0), est.newest_pose("part", 0)
    assert r1 is not None
    assert part is not None
    assert r1[:3] == pytest.approx(body, abs=1e-12)
    assert part[:3] == pytest.approx(seen, abs=1e-12)
