"""`tandem synthesize` end to end: the written scenario is what `verify` then checks, and bad requests are
refused before any search starts."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tandem.cli.main import main
from tandem.config.scenario_file import load_scenario
from tandem.config.shipped import SHIPPED_DIR

L_SHAPE = str(SHIPPED_DIR / "l_shape.toml")


@pytest.mark.slow
def test_synthesize_writes_a_scenario_that_verify_then_checks(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "synth.toml"
    args = ["synthesize", L_SHAPE, "--motions", "y+", "theta-", "--samples", "32", "--budget-s", "20"]
    assert main([*args, "--seed", "5", "--out", str(out), "--json", "--jobs", "2"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert [m["motion"] for m in report["motions"]] == ["y+", "theta-"]
    for m in report["motions"]:
        # The budget of 20 s screens 10 candidates a motion; the last round has the asked samples.
        assert m["candidates_per_round"][0] == 10
        assert m["chosen"]["samples"] == 32
        assert m["chosen"]["box"] is not None
        assert m["chosen"]["outside_bounds"] == 0
    y_plus = report["motions"][0]
    assert y_plus["robust"] is True  # both contacts across the 1 m bottom edge: no sample fails
    synthesized = load_scenario(out)
    chosen = y_plus["chosen"]["primitive"]
    row = synthesized.primitive("y+")
    assert (row.robots[0].vertex, row.robots[0].s_m, row.robots[0].phi_rad) == (
        chosen["robot1"]["vertex"],
        chosen["robot1"]["s_m"],
        chosen["robot1"]["phi_rad"],
    )
    # verify reads the file unchanged, on samples the search never drew.
    assert main(["verify", "y+", "--scenario", str(out), "--samples", "64", "--seed", "999", "--json"]) == 0
    check = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["primitives"][0]
    assert check["pass_rate"] >= 0.98
    assert check["outside_bounds"] == 0


@pytest.mark.slow
def test_a_triangle_gets_a_push_along_its_hypotenuse_and_a_rotation_with_an_envelope_bound(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """No parallel edges: Table I's family gave it x+ and y+ only; the rotation is bounded by its envelope."""
    out = tmp_path / "tri.toml"
    args = ["synthesize", "triangle", "--motions", "tr225", "theta+", "--samples", "32", "--budget-s", "20"]
    assert main([*args, "--out", str(out), "--json", "--jobs", "2"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for m in report["motions"]:
        assert m["chosen"] is not None, m["motion"]
        assert m["chosen"]["box"] is not None
        assert m["chosen"]["outside_bounds"] == 0
    tr225, theta = report["motions"]
    assert tr225["chosen"]["box"]["frame_deg"] == pytest.approx(-135.0)  # the box along the push
    assert tr225["robust"] is True
    assert theta["chosen"]["pass_rate"] >= 0.9
    assert main(["verify", "theta+", "--scenario", str(out), "--samples", "40", "--seed", "999", "--json"]) == 0
    check = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["primitives"][0]
    assert check["bounds_source"] == "envelope"
    assert check["outside_bounds"] == 0


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--out", L_SHAPE], "is the input scenario"),
        (["--out", "/nonexistent-dir/x.toml"], "expected a file in an existing directory"),
        (["--out", "OUT", "--set", "primitives[0].distance_m=0.9"], "array item cannot be carried"),
    ],
)
def test_bad_requests_are_refused_before_the_search(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    argv = [str(tmp_path / "x.toml") if a == "OUT" else a for a in argv]
    assert main(["synthesize", L_SHAPE, *argv]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x.toml").exists()


def test_unknown_motions_are_a_usage_error(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as info:
        main(["synthesize", L_SHAPE, "--motions", "z+", "--out", str(tmp_path / "x.toml")])
    assert info.value.code == 2
    assert "motion 'z+': expected one of x+ y+ x- y- theta+ theta- or trDDD" in capsys.readouterr().err


def test_a_part_without_primitives_loads_and_every_command_that_needs_them_says_how_to_make_them(
    capsys: pytest.CaptureFixture[str],
) -> None:
    t_shape = str(SHIPPED_DIR / "t_shape.toml")
    assert load_scenario(t_shape).primitives == ()
    assert main(["verify", "--scenario", t_shape]) == 2
    assert "has no primitives to verify: make them with `tandem synthesize`" in capsys.readouterr().err
    assert main(["plan", t_shape]) == 2
    assert "has no translation primitive" in capsys.readouterr().err
    # Its synthesised scenario has them all, and the part is the T's.
    synth = load_scenario(SHIPPED_DIR / "t_shape_synth.toml")
    assert [p.name for p in synth.primitives] == ["x+", "y+", "x-", "y-", "theta+", "theta-"]
    assert len(synth.part.vertices_m) == 8
