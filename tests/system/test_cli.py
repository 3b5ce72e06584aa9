"""The `tandem` commands end to end, as a user runs them (a real subprocess, real files)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tandem.cli.commands.contact import solve_input
from tandem.cli.main import main
from tandem.config.contact_input import build_contact_problem, read_contact_input
from tandem.config.scenario_file import load_scenario
from tandem.config.shipped import SHIPPED_DIR
from tests.conftest import REPO, SCENARIO
from tests.oracle.fb_solver import OracleProblem
from tests.oracle.fb_solver import solve as oracle_solve

DATA = REPO / "tests" / "data"


def tandem(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(
        [sys.executable, "-m", "tandem.cli", *args], cwd=REPO, capture_output=True, text=True, timeout=600, check=False
    )
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def last_json(proc: subprocess.CompletedProcess[str]) -> dict[str, Any]:
    out: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    return out


def test_contact_reports_three_solutions_of_a_recorded_state() -> None:
    """Regression: a +θ state from the Monte Carlo (seed 0, sample 333) has three distinct solutions."""
    out = last_json(tandem("contact", str(DATA / "theta_plus_three_solutions.json"), "--json"))
    assert out["count"] == 3
    modes = sorted(tuple(s["modes"]) for s in out["solutions"])
    assert modes == [("sep", "slp"), ("sln", "slp"), ("sln", "stick")]
    twists = np.array([s["twist"] for s in out["solutions"]])
    assert len({tuple(round(float(v), 6) for v in t) for t in twists}) == 3


def test_contact_solutions_agree_with_the_oracle_on_the_recorded_state() -> None:
    cfg = read_contact_input(DATA / "theta_plus_three_solutions.json")
    p, _ = build_contact_problem(cfg)
    length = float(p.length_scale_m[0])
    ours = [np.array(s["twist"]) for s in solve_input(cfg)["solutions"]]
    oracle = oracle_solve(OracleProblem.from_arrays(p, 0), starts=150, seed=1)
    assert oracle
    scale = np.array([1.0, 1.0, length])
    hits = {min(range(3), key=lambda k: float(np.sum(np.abs((o.twist - ours[k]) * scale)))) for o in oracle}
    for o in oracle:
        assert min(float(np.sum(np.abs((o.twist - m) * scale))) for m in ours) < 1e-6
    assert len(hits) >= 2  # the independent solver confirms more than one distinct solution


def test_contact_rejects_a_bad_file_with_its_field_and_line(tmp_path: Path) -> None:
    cfg = json.loads((DATA / "theta_plus_three_solutions.json").read_text())
    cfg["mu_c"] = -0.5
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(cfg, indent=2))
    proc = tandem("contact", str(bad), check=False)
    assert proc.returncode == 2
    line = next(i for i, ln in enumerate(bad.read_text().splitlines(), start=1) if '"mu_c"' in ln)
    assert f"{bad}:{line}: mu_c: expected a number in [0, 10], found -0.5" in proc.stderr


def test_rollout_nominal_prints_the_final_displacement() -> None:
    out = last_json(tandem("rollout", "theta+", "--distance", "0.4", "--nominal", "--json"))
    assert out["final"][2] == pytest.approx(33.5, abs=0.06)
    assert out["solutions_max"] >= 1
    assert out["max_force"] > 5.0  # the rigid model needs more than t_max for rotations
    text = tandem("rollout", "x+", "--distance", "0.2", "--nominal").stdout
    assert "x +0.2000 m" in text


def test_bounds_json_is_the_start_frame_box() -> None:
    out = last_json(tandem("bounds", "x+", "--distance", "1", "--form", "printed", "--json"))
    assert out["x"] == pytest.approx([0.96, 1.04])
    assert out["theta_deg"][1] == pytest.approx(math.degrees(math.radians(5) + math.atan(0.04 / 0.76)))


def test_verify_json_has_every_field_the_issue_names() -> None:
    out = last_json(tandem("verify", "x+", "theta-", "--samples", "12", "--seed", "3", "--distance", "0.2", "--json"))
    assert [r["primitive"] for r in out["primitives"]] == ["x+", "theta-"]
    for r in out["primitives"]:
        for key in (
            "primitive",
            "samples",
            "passed",
            "pass_rate",
            "failure_upper_95",
            "failures",
            "observed",
            "outside_bounds",
            "max_force",
            "multi_solution_steps",
        ):
            assert key in r
        assert set(r["failures"]) >= {"contact", "force", "speed", "vertex", "no_solution"}
        assert r["samples"] == 12


def test_verify_results_do_not_depend_on_parallelism() -> None:
    args = ("verify", "x+", "y-", "--samples", "10", "--seed", "9", "--distance", "0.15", "--json")
    serial = last_json(tandem(*args, "--jobs", "1"))
    parallel = last_json(tandem(*args, "--jobs", "2"))
    assert serial["primitives"] == parallel["primitives"]


def test_bad_input_exits_2_with_a_named_problem(tmp_path: Path) -> None:
    proc = tandem("verify", "z+", "--samples", "5", check=False)
    assert proc.returncode == 2
    assert "unknown primitive(s) z+" in proc.stderr
    proc = tandem("bounds", "x+", "--set", "part.mass_kg=-1", check=False)
    assert proc.returncode == 2
    assert "--set: part.mass_kg: expected a number in [0.001, 1000] [kg], found -1" in proc.stderr
    proc = tandem("scenario", "--scenario", str(tmp_path / "none.toml"), check=False)
    assert proc.returncode == 2
    assert "expected a readable TOML file" in proc.stderr


def test_contact_takes_left_out_keys_from_the_scenarios_mechanics(tmp_path: Path) -> None:
    """g, the contact gap and the smoothing a file leaves out are the scenario's `[mechanics]` values."""
    cfg = json.loads((DATA / "theta_plus_three_solutions.json").read_text())
    assert not {"g_m_s2", "contact_gap_m", "smoothing"} & set(cfg)
    mechanics = load_scenario(SCENARIO).mechanics
    explicit = tmp_path / "explicit.json"
    explicit.write_text(
        json.dumps(
            {
                **cfg,
                "g_m_s2": mechanics.g_m_s2,
                "contact_gap_m": mechanics.contact_gap_m,
                "smoothing": mechanics.smoothing,
            }
        )
    )
    left_out = last_json(tandem("contact", str(DATA / "theta_plus_three_solutions.json"), "--json"))
    assert last_json(tandem("contact", str(explicit), "--json")) == left_out
    assert left_out["solutions"][0]["lambda_n"] == pytest.approx([1.325945, 1.305281], abs=1e-6)
    # Half the gravity through the scenario: every support load, so every contact force, halves; the motion
    # (velocity-driven robots, quasi-static part) stays.
    half = last_json(
        tandem(
            "contact",
            str(DATA / "theta_plus_three_solutions.json"),
            "--scenario",
            str(SCENARIO),
            "--set",
            f"mechanics.g_m_s2={mechanics.g_m_s2 / 2}",
            "--json",
        )
    )
    assert half["count"] == left_out["count"] == 3
    for h, full in zip(half["solutions"], left_out["solutions"], strict=True):
        assert h["modes"] == full["modes"]
        assert h["twist"] == pytest.approx(full["twist"], abs=1e-12)
        assert h["lambda_n"] == pytest.approx([0.5 * x for x in full["lambda_n"]], abs=1e-9)
    # A value the file gives wins over the scenario's.
    assert last_json(tandem("contact", str(explicit), "--set", "mechanics.g_m_s2=1.0", "--json")) == left_out


def test_the_scenario_given_as_option_or_positional_gives_the_same_result(capsys: pytest.CaptureFixture[str]) -> None:
    """In this process (the forms differ in parsing only; the subprocess tests above cover the console script)."""

    def run(*args: str) -> dict[str, Any]:
        assert main([*args, "--json"]) == 0
        out: dict[str, Any] = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        return out

    tiny = str(DATA / "tiny_task.toml")
    by_option = run("scenario", "--scenario", tiny)
    assert run("scenario", tiny) == by_option
    assert by_option["scenario"]["name"] == "assembly_tiny"
    assert by_option["scenario"]["task"]["start"] == [9.3, 1.6, 0.0]
    plans = [run("plan", *form) for form in ((tiny,), ("--scenario", tiny))]
    for p in plans:
        p.pop("planning_time_s")
    assert plans[0] == plans[1]
    assert plans[0]["nominal_outcome"] == "goal"
    assert plans[0]["path_length_m"] == pytest.approx(0.8)  # start 9.3 → staging 9.5 → goal 10.1, straight
    reference = str(SHIPPED_DIR / "l_shape.toml")
    box = run("bounds", "x+", "--distance", "1", "--form", "printed", "--scenario", reference)
    assert box == run("bounds", "x+", "--distance", "1", "--form", "printed")
    assert box["x"] == pytest.approx([0.96, 1.04])


def test_two_different_scenarios_exit_2_before_anything_runs() -> None:
    tiny, short = str(DATA / "tiny_task.toml"), str(DATA / "short_task.toml")
    proc = tandem("plan", tiny, "--scenario", short, "--json", check=False)
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert f"tandem plan: error: two different scenarios: SCENARIO {tiny} and --scenario {short}" in proc.stderr
    proc = tandem("trials", "--n", "0", tiny, check=False)
    assert proc.returncode == 2
    assert "tandem trials: error: argument --n: expected an integer ≥ 1, found '0'" in proc.stderr
