"""`tandem crosscheck` end to end with real MuJoCo: agreement at the primitives' speed, disagreement when the part's
inertia dominates, and the usage errors.

Measured (MuJoCo 4.2.0, `crosscheck.mjcf.ModelSettings()` defaults, scenario `assembly`, nominal push):
x+ at K = 1 ends 0.63 cm beyond the quasi-static pose, all of it the part coasting v²/(2 μ_s g) = 0.64 cm after
the robots stop, 0.00° apart; theta+ turns the same (Δθ 0.07°) but its centre lands 2.67 cm away, at every speed
scale from 0.25 to 2 (a difference of the contact models in a squeeze, not of inertia: docs/crosscheck.md).
At K = 20 (2 m/s) x+ coasts 2.5 m.
"""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any

import pytest

from tests.conftest import REPO


def crosscheck(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tandem.cli", "crosscheck", "--scenario", "assembly", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


def last_json(proc: subprocess.CompletedProcess[str]) -> dict[str, Any]:
    out: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    return out


def test_at_the_primitives_speed_x_plus_agrees_with_the_quasi_static_rollout() -> None:
    proc = crosscheck("x+", "--json")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (rec,) = last_json(proc)["primitives"]
    (push,) = rec["samples"]
    assert rec["agrees"]
    assert push["quasi_static"][0] == pytest.approx(1.0, abs=1e-6)
    # 0.63 cm measured: the coast after the robots stop, v² / (2 μ_s g) with v = 0.1 m/s, μ_s = 0.08.
    assert 0.5 < push["delta_position_cm"] < 0.8
    assert push["delta_angle_deg"] < 0.05
    assert push["mujoco_release"][0] == pytest.approx(1.0, abs=1e-3)


def test_at_the_primitives_speed_theta_plus_turns_alike_and_its_centre_lands_within_3_cm() -> None:
    # 1 cm is too tight for the rotations (2.67 cm measured, speed-independent): the default exits 1 …
    strict = crosscheck("theta+", "--json")
    assert strict.returncode == 1
    (rec,) = last_json(strict)["primitives"]
    (push,) = rec["samples"]
    assert push["delta_angle_deg"] < 0.2
    assert 2.0 < push["delta_position_cm"] < 3.0
    # … and within 3 cm the engines agree.
    loose = crosscheck("theta+", "--tolerance-m", "0.03", "--json")
    assert loose.returncode == 0, loose.stdout + loose.stderr
    assert last_json(loose)["agrees"]


def test_twenty_times_faster_the_part_coasts_on_and_crosscheck_flags_it() -> None:
    proc = crosscheck("x+", "--speed-scale", "20")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "DIFFERS" in proc.stdout
    out = last_json(crosscheck("x+", "--speed-scale", "20", "--json"))
    (rec,) = out["primitives"]
    assert not out["agrees"]
    assert rec["speed_m_s"] == pytest.approx(2.0)
    # The part leaves the robots at 2 m/s and coasts (2 m/s)² / (2 μ_s g) ≈ 2.5 m on the support friction.
    assert rec["max_delta_position_cm"] > 200.0


def test_an_unknown_primitive_is_a_usage_error() -> None:
    proc = crosscheck("z+")
    assert proc.returncode == 2
    assert "unknown primitive(s) z+" in proc.stderr
    assert "valid: x+ y+ x- y- theta+ theta-" in proc.stderr


def test_a_speed_scale_that_is_not_positive_is_a_usage_error() -> None:
    for value in ("0", "-2", "nan"):
        proc = crosscheck("x+", "--speed-scale", value)
        assert proc.returncode == 2, value
        assert "--speed-scale" in proc.stderr
        assert "expected a number > 0" in proc.stderr
