"""The command line as parsed: one `--scenario` everywhere, and bad values refused before any work starts."""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import pytest

from tandem.cli.main import COMMANDS, build_parser, main
from tandem.cli.options import DEFAULT_SCENARIO, TASK_SCENARIO
from tests.conftest import REPO

TINY = str(REPO / "tests" / "data" / "tiny_task.toml")
SHORT = str(REPO / "tests" / "data" / "short_task.toml")
CONTACT = str(REPO / "tests" / "data" / "theta_plus_three_solutions.json")

# Every command that reads a scenario: the arguments it needs besides the scenario, whether it also takes the
# file as a positional SCENARIO, and its default (None: it needs one).
SCENARIO_COMMANDS: dict[str, tuple[tuple[str, ...], bool, str | None]] = {
    "verify": ((), False, DEFAULT_SCENARIO),
    "bounds": (("x+",), False, DEFAULT_SCENARIO),
    "rollout": (("x+",), False, DEFAULT_SCENARIO),
    "contact": ((CONTACT,), False, DEFAULT_SCENARIO),
    "scenario": ((), True, DEFAULT_SCENARIO),
    "plan": ((), True, None),
    "trials": ((), True, None),
    "run": ((), True, TASK_SCENARIO),
    "daemon": (("--robot", "r1", "--port", "/dev/null", "--connect", "tcp/127.0.0.1:7447"), True, None),
    "sim-cell": (("--connect", "tcp/127.0.0.1:7447"), True, None),
}
# `tandem run` still declares its own positional (tandem/cli/commands/run.py); it joins once that file calls
# add_scenario_options. Strict xfail: the day it passes, this mark has to go.
PENDING: dict[str, str] = {}


def commands(positional_only: bool = False) -> list[object]:
    out: list[object] = []
    for name, (_, positional, _) in SCENARIO_COMMANDS.items():
        if positional_only and not positional:
            continue
        marks = [pytest.mark.xfail(strict=True, reason=PENDING[name])] if name in PENDING else []
        out.append(pytest.param(name, marks=marks, id=name))
    return out


def parse(argv: Sequence[str]) -> argparse.Namespace:
    return build_parser().parse_args(list(argv))


def refused(argv: Sequence[str], capsys: pytest.CaptureFixture[str]) -> str:
    """The usage error `argv` ends with (exit status 2, at parse time)."""
    with pytest.raises(SystemExit) as info:
        parse(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "usage: tandem" in err
    return err.strip().splitlines()[-1]


def settings(args: argparse.Namespace) -> dict[str, object]:
    """What a command sees: every parsed value but the bookkeeping of which form gave the scenario."""
    return {k: v for k, v in vars(args).items() if not k.startswith("_") and k != "run"}


@pytest.mark.parametrize("command", commands())
def test_every_scenario_command_takes_the_scenario_option(command: str) -> None:
    rest, _, default = SCENARIO_COMMANDS[command]
    args = parse([command, *rest, "--scenario", TINY, "--set", "task.E_p_m=0.25"])
    assert args.scenario == TINY
    assert args.overrides == ["task.E_p_m=0.25"]
    if default is not None:
        assert parse([command, *rest]).scenario == default


@pytest.mark.parametrize("command", commands(positional_only=True))
def test_the_positional_form_is_the_same_as_the_option(command: str) -> None:
    rest, _, _ = SCENARIO_COMMANDS[command]
    by_option = settings(parse([command, *rest, "--scenario", TINY]))
    assert settings(parse([command, TINY, *rest])) == by_option
    assert settings(parse([command, *rest, TINY])) == by_option
    # Both forms, naming the same file: allowed.
    assert settings(parse([command, TINY, *rest, "--scenario", TINY])) == by_option


@pytest.mark.parametrize("command", commands(positional_only=True))
def test_two_different_scenarios_are_a_usage_error(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    rest, _, _ = SCENARIO_COMMANDS[command]
    for argv in ([command, TINY, *rest, "--scenario", SHORT], [command, "--scenario", SHORT, *rest, TINY]):
        line = refused(argv, capsys)
        assert f"two different scenarios: SCENARIO {TINY} and --scenario {SHORT}; give one" in line


@pytest.mark.parametrize("command", ["plan", "trials", "daemon", "sim-cell"])
def test_a_command_without_a_default_needs_a_scenario(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    rest, _, _ = SCENARIO_COMMANDS[command]
    line = refused([command, *rest], capsys)
    assert line.endswith("error: a scenario is needed: give it as SCENARIO or as --scenario FILE")


def test_a_scenario_that_does_not_exist_is_refused_at_parse_time(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "none.toml"
    line = refused(["bounds", "x+", "--scenario", str(missing)], capsys)
    expected = "expected a readable TOML file or the name of a shipped scenario (assembly, assembly_synth,"
    assert f"argument --scenario: {missing}: {expected}" in line
    assert line.endswith("warehouse_synth), found no such file")
    line = refused(["plan", str(missing)], capsys)
    assert f"argument SCENARIO: {missing}: {expected}" in line
    line = refused(["plan", "assembl"], capsys)
    assert f"argument SCENARIO: assembl: {expected}" in line


def test_a_shipped_scenario_is_found_by_name_from_any_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 21 §2: `tandem plan assembly` from outside the repository reads the shipped file."""
    monkeypatch.chdir(tmp_path)
    assert main(["scenario", "assembly", "--json"]) == 0
    shown = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert shown["scenario"]["name"] == "assembly"
    assert main(["scenario", "--scenario", "t_shape_synth.toml", "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["scenario"]["name"] == "t_shape_synth"
    # A file of that name in the working directory wins over the shipped one.
    (tmp_path / "assembly").write_text('extends = "assembly"\nname = "local_assembly"\n')
    assert main(["scenario", "assembly", "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["scenario"]["name"] == "local_assembly"


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["verify", "--samples", "0"], "argument --samples: expected an integer ≥ 1, found '0'"),
        (["verify", "--samples", "many"], "argument --samples: expected an integer ≥ 1, found 'many'"),
        # Issue 21: a count no run could finish is refused before anything runs (it gave no answer in 20 s).
        (["verify", "--samples", "1000000000000"], "argument --samples: expected at most 1,000,000"),
        (["trials", "assembly", "--n", "2000000"], "argument --n: expected at most 1,000,000"),
        (["synthesize", "--out", "x.toml", "--budget-s", "1e12"], "argument --budget-s: expected a number ≤ 86400"),
        (["verify", "--seed", "-1"], "argument --seed: expected an integer ≥ 0, found '-1'"),
        (["verify", "--jobs", "0"], "argument --jobs: expected an integer ≥ 1, found '0'"),
        (["verify", "--distance", "0"], "argument --distance: expected a number > 0, found '0'"),
        (["bounds", "x+", "--distance", "nan"], "argument --distance: expected a number > 0, found 'nan'"),
        (["rollout", "x+", "--distance", "inf"], "argument --distance: expected a number > 0, found 'inf'"),
        (["rollout", "x+", "--trials", "0"], "argument --trials: expected an integer ≥ 1, found '0'"),
        (["rollout", "x+", "--seed", "1.5"], "argument --seed: expected an integer ≥ 0, found '1.5'"),
        (["rollout", "x+", "--png", "out.txt"], "argument --png: expected an image file name ending in one of"),
        (["scenario", "--set", "phi.t_max_N"], "argument --set: expected KEY.PATH=VALUE (e.g. phi.t_max_N=6)"),
        (["plan", TINY, "--seed", "-3"], "argument --seed: expected an integer ≥ 0, found '-3'"),
        (["plan", TINY, "--png", "plan.docx"], "argument --png: expected an image file name ending in one of"),
        (["trials", TINY, "--n", "0"], "argument --n: expected an integer ≥ 1, found '0'"),
        (["run", TINY, "--speed", "0"], "argument --speed: expected a number > 0, found '0'"),
        (["run", TINY, "--speed", "-2"], "argument --speed: expected a number > 0, found '-2'"),
        (["run", TINY, "--speed", "nan"], "argument --speed: expected a number > 0, found 'nan'"),
        (["run", TINY, "--cell", "a/b"], "argument --cell: cell name 'a/b' must be one key chunk"),
        (
            ["daemon", TINY, "--robot", "r1", "--port", "/dev/null", "--sensor-timeout", "0"],
            "argument --sensor-timeout",
        ),
        (["keys", "k", "--days", "0"], "argument --days: expected an integer ≥ 1, found '0'"),
        (["trials", TINY, "--jobs", "-2"], "argument --jobs: expected an integer ≥ 1, found '-2'"),
        (["contact", "nope.json"], "argument FILE.json: nope.json: no such file"),
        (["logs", "info", "nope.mcap"], "argument FILE: nope.mcap: no such file"),
        (["inspect", "nope.mcap"], "argument FILE: nope.mcap: no such file"),
        (["replay", "nope.mcap"], "argument FILE: nope.mcap: no such file"),
        (["replay", CONTACT, "--rate", "0"], "argument --rate: expected a number > 0, found '0'"),
        (["replay", CONTACT, "--listen", "7447"], "argument --listen: expected a Zenoh endpoint PROTOCOL/ADDRESS"),
        (
            ["tracker", "--system", "mock", "--bodies", "part"],
            "argument --bodies: --bodies item 'part' is not CELL=NAME (e.g. part=lshape)",
        ),
        (
            ["tracker", "--system", "mock", "--bodies", "part=a", "--option", "=x"],
            "argument --option: expected KEY=VALUE, found '=x'",
        ),
        (
            ["tracker", "--system", "mock", "--bodies", "part=a", "--cell", "lab/1"],
            "argument --cell: cell name 'lab/1' must be one key chunk of letters, digits, '_' or '-'",
        ),
        (
            ["tracker", "--system", "mock", "--bodies", "part=a", "--frames", "0"],
            "argument --frames: expected an integer ≥ 1, found '0'",
        ),
        (
            ["tracker", "--system", "mock", "--bodies", "part=a", "--connect", "localhost"],
            "argument --connect: expected a Zenoh endpoint PROTOCOL/ADDRESS like tcp/127.0.0.1:7447, found",
        ),
    ],
)
def test_a_bad_value_is_refused_at_parse_time(
    argv: list[str], expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert expected in refused(argv, capsys)


def test_logs_recover_refuses_to_overwrite(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "fixed.mcap"
    out.write_bytes(b"")
    assert f"argument OUT: {out}: exists; not overwriting it" in refused(["logs", "recover", CONTACT, str(out)], capsys)


def test_good_values_arrive_typed() -> None:
    args = parse(["trials", TINY, "--n", "3", "--seed", "0", "--jobs", "2", "--png", "runs.png"])
    assert (args.n, args.seed, args.jobs, args.png) == (3, 0, 2, Path("runs.png"))
    args = parse(["bounds", "x+", "--distance", "0.25"])
    assert args.distance == 0.25
    args = parse(["tracker", "--system", "mock", "--bodies", "part=lshape,r1=c1", "--option", "a=b=c"])
    assert args.bodies == {"part": "lshape", "r1": "c1"}
    assert args.option == [("a", "b=c")]
    assert args.host == "localhost"  # HardwareTrackerSpec's default


def test_a_named_command_imports_only_its_own_module() -> None:
    # In a fresh interpreter: this one has imported every command already.
    probe = (
        "import sys\n"
        "from tandem.cli.main import main\n"
        "assert main(['scenario', 'l_shape', '--json']) == 0\n"
        "print(sorted(m for m in sys.modules if m.startswith('tandem.cli.commands.')))\n"
        "print('numba' in sys.modules, 'zenoh' in sys.modules)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True, timeout=120, check=True
    ).stdout.splitlines()
    assert out[-2:] == ["['tandem.cli.commands.scenario']", "False False"]


def test_every_command_is_listed_in_the_full_parser(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        parse(["--help"])
    listed = capsys.readouterr().out
    for name in COMMANDS:
        assert f"    {name} " in listed


@pytest.mark.parametrize(
    "argv",
    [
        ["daemon", TINY, "--robot", "r1", "--port", "/dev/null", "--listen", "tcp/0.0.0.0:7999"],
        ["replay", CONTACT, "--listen", "tcp/10.0.0.5:7447"],
    ],
)
def test_no_command_listens_off_loopback_without_authentication(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "refusing to listen on" in err
    assert "without authentication" in err


def test_an_out_that_is_the_input_or_a_file_it_extends_is_refused_by_identity(tmp_path: Path) -> None:
    """Issue 25: `synthesize`/`calibrate --out` through a hard link to the input, or naming the file the input
    extends (another spelling of its path, a symbolic link), would lose that file; refused before any work."""
    from tandem.cli.options import derived_scenario_out, write_scenario_out
    from tandem.errors import UsageError

    base = tmp_path / "base.toml"
    base.write_text('extends = "l_shape"\nname = "base"\n')
    lab = tmp_path / "lab.toml"
    lab.write_text('extends = "base.toml"\nname = "lab"\n')
    os.link(lab, tmp_path / "lab_link.toml")
    (tmp_path / "base_sym.toml").symlink_to(base)
    (tmp_path / "sub").mkdir()
    for out, why in (
        (tmp_path / "lab_link.toml", "is the input scenario"),
        (tmp_path / "sub" / ".." / "base.toml", f"is {base}, which the input extends"),
        (tmp_path / "base_sym.toml", f"is {base}, which the input extends"),
    ):
        with pytest.raises(UsageError, match=re.escape(why)):
            derived_scenario_out(out, lab, "synthesised")
    derived_scenario_out(tmp_path / "new.toml", lab, "synthesised")  # a new file is fine
    # Writing replaces the file instead of writing through it: what a hard link shared keeps its content.
    out = tmp_path / "out.toml"
    os.link(base, out)
    write_scenario_out(out, "name = 'x'\n")
    assert base.read_text() == 'extends = "l_shape"\nname = "base"\n'
    assert out.read_text() == "name = 'x'\n"
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # no temporary left


def test_an_output_in_a_place_it_cannot_be_written_is_refused_before_any_work(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 25: an output whose parent is a file ended in a traceback (`inspect --rrd`, `plan --png`), and
    `run --log` in an unwritable place only after the planning; `--log` with `--no-log` was ignored."""
    a_file = tmp_path / "file"
    a_file.write_text("")
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    assert f"{a_file / 'x.rrd'}: cannot write it there ({a_file} is not a directory)" in refused(
        ["inspect", CONTACT, "--rrd", str(a_file / "x.rrd")], capsys
    )
    assert f"({a_file} is not a directory)" in refused(["plan", TINY, "--png", str(a_file / "p.png")], capsys)
    if os.geteuid() != 0:  # root writes anywhere
        assert f"({locked} is not writable)" in refused(["run", TINY, "--log", str(locked / "r.mcap")], capsys)
    from tandem.cli.main import main

    assert main(["run", TINY, "--log", str(tmp_path / "r.mcap"), "--no-log"]) == 2
    assert "--log and --no-log exclude each other" in capsys.readouterr().err


def test_a_part_larger_than_the_workspace_is_refused_before_any_synthesis(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 25: such a part was synthesised as robust; a 1 × 1 m L-shape in a 0.3 m square fits at no heading."""
    from tandem.cli.main import main

    out = tmp_path / "never.toml"
    assert main(["synthesize", "l_shape", "--set", "workspace.bounds_m=[0.0, 0.0, 0.3, 0.3]", "--out", str(out)]) == 2
    assert "does not fit in the workspace (0.30 × 0.30 m) at any heading" in capsys.readouterr().err
    assert not out.exists()
    from geometry.part import PartGeometry
    from planner.workspace import fits_in_workspace
    from tandem.config.scenario_file import load_scenario

    part = PartGeometry.from_spec(load_scenario("l_shape").part)
    assert fits_in_workspace(part.vertices, (0.0, 0.0, 12.0, 8.0))[0]
