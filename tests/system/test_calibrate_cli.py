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
        (("--robot", "r1", "--backend", "hardware"), "--backend hardware: the calibration drive on a real base"),
        (("--robot", "r1", "--free-radius-m", "0.3"), "--free-radius-m 0.3: a free area of radius 0.3 m"),
    ],
)
def test_calibrate_refuses_what_it_cannot_do_before_any_work(tmp_path: Path, args: tuple[str, ...], says: str) -> None:
    out = tmp_path / "x.toml"
    proc = tandem("calibrate", "assembly", *args, "--out", str(out), check=False)
    assert proc.returncode == 2, proc.stderr
    assert says in proc.stderr
    assert not out.exists()
