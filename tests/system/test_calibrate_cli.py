"""`tandem calibrate` as a user runs it: the fit on the simulated cell, the file it writes, its refusals."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from tandem.config.scenario_file import load_scenario
from tests.system.test_cli import last_json, tandem

CELL = ("--set", "sim_cell.wheel_scale_max=0.03", "--set", "sim_cell.marker_offset_max_m=0.04")


@pytest.mark.slow
def test_calibrate_writes_a_scenario_whose_control_uses_the_fit(tmp_path: Path) -> None:
    out = tmp_path / "cell_r2.toml"
    report = last_json(
        tandem("calibrate", "assembly", "--robot", "r2", "--seed", "3", *CELL, "--out", str(out), "--json")
    )
    fit, truth = report["fit"], report["truth"]
    assert fit["converged"]
    assert report["farthest_m"] + 0.15 <= 1.0
    for name in ("left_scale", "right_scale"):
        assert abs(fit[name]["value"] - truth[name]) < 0.01
    for name in ("marker_x_m", "marker_y_m"):
        assert abs(fit[name]["value"] - truth[name]) < 0.005
    sc = load_scenario(out)
    cal = sc.calibration_of("r2")
    assert cal.left_scale == fit["left_scale"]["value"]
    assert cal.marker[0] == fit["marker_x_m"]["value"]
    assert math.degrees(cal.marker[2]) == pytest.approx(fit["marker_theta_deg"]["value"], abs=1e-9)
    # The --set values the cell was simulated with hold in the file: its runs are on the cell that was measured.
    assert sc.sim_cell.wheel_scale_max == 0.03
    assert sc.calibration_of("r1").marker == (0.0, 0.0, 0.0)


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (("--robot", "r3"), "--robot r3: not a robot of assembly"),
        (("--robot", "r1", "--backend", "hardware"), "--backend hardware needs a [hardware] section"),
        (("--robot", "r1", "--keys", "k"), "--keys and --insecure are for --backend hardware"),
        (("--robot", "r1", "--free-radius-m", "0.3"), "--free-radius-m 0.3: a free area of radius 0.3 m"),
    ],
)
def test_calibrate_refuses_what_it_cannot_do_before_any_work(tmp_path: Path, args: tuple[str, ...], says: str) -> None:
    out = tmp_path / "x.toml"
    proc = tandem("calibrate", "assembly", *args, "--out", str(out), check=False)
    assert proc.returncode == 2, proc.stderr
    assert says in proc.stderr
    assert not out.exists()


def test_the_parts_marker_is_calibrated_from_the_part_at_a_known_pose_and_kept_beside_the_robots(
    tmp_path: Path,
) -> None:
    robots = tmp_path / "robots.toml"
    robots.write_text('schema_version = 1\nextends = "assembly"\n\n[calibration.r1]\nleft_scale = 1.01\n', "utf-8")
    out = tmp_path / "cell.toml"
    part_cell = ("--set", "sim_cell.part_marker_offset_max_m=0.03", "--set", "sim_cell.part_marker_heading_max_deg=3")
    args = ("calibrate", str(robots), "--part", "--at", "2", "3.5", "40", "--seed", "4", *part_cell, "--out", str(out))
    report = last_json(tandem(*args, "--json"))
    marker, truth = report["marker"], report["truth"]
    # The tracker's noise averaged over 2 s: within a millimetre and a tenth of a degree of the truth.
    assert abs(marker[0] - truth[0]) < 0.001
    assert abs(marker[1] - truth[1]) < 0.001
    assert abs(marker[2] - truth[2]) < 0.1
    assert math.hypot(truth[0], truth[1]) > 0.005, "a cell without a marker offset to find"
    sc = load_scenario(out)
    assert sc.calibration_of("part").marker == pytest.approx((marker[0], marker[1], math.radians(marker[2])))
    assert sc.calibration_of("r1").left_scale == 1.01
    proc = tandem("calibrate", "assembly", "--part", "--out", str(tmp_path / "y.toml"), check=False)
    assert proc.returncode == 2
    assert "--part: give where the part lies, --at X Y DEG" in proc.stderr


def test_the_start_skew_is_measured_against_e_d() -> None:
    nominal = last_json(tandem("calibrate", "assembly", "--skew", "--json"))
    assert nominal["within_E_d"]
    # The nominal cell: both bases alike, one frame stream: the onsets agree within a few milliseconds.
    assert nominal["skew_ms"] < 10.0
    # Bases whose wheels differ by up to 6 % from each other reach speed at different times: the fitted onsets
    # part by tens of milliseconds, a lead of a few millimetres, still inside E_d (4 cm).
    odd_cell = ("--seed", "1", "--set", "sim_cell.wheel_scale_max=0.03")
    odd = last_json(tandem("calibrate", "assembly", "--skew", *odd_cell, "--json"))
    assert odd["skew_ms"] > 2.0 * nominal["skew_ms"]
    assert odd["lead_m"] == pytest.approx(odd["skew_ms"] * 1e-3 * odd["speed_m_s"])
    assert odd["within_E_d"]
    proc = tandem("calibrate", "assembly", "--skew", "--set", "errors.E_d_m=0.0001", check=False)
    assert proc.returncode == 1
    assert "BEYOND the model's E_d = 0.1 mm" in proc.stdout
