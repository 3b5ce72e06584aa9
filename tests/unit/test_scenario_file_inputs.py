"""What the scenario loader refuses before it parses: not a regular file, too large, not UTF-8; and a name that
could steer a file path."""

from __future__ import annotations

import datetime
import os
import threading
from pathlib import Path

import pytest

from tandem.config.scenario_file import MAX_SCENARIO_BYTES, ScenarioError, load_scenario
from tandem.config.shipped import SHIPPED_DIR
from tandem.run.log import default_log_path

L_SHAPE = SHIPPED_DIR / "l_shape.toml"


def test_a_fifo_is_refused_without_blocking(tmp_path: Path) -> None:
    fifo = tmp_path / "scenario.toml"
    os.mkfifo(fifo)
    outcome: list[BaseException] = []
    # Opening a FIFO for reading would block until a writer appears: the loader must not open it at all.
    worker = threading.Thread(target=lambda: _capture(outcome, fifo), daemon=True)
    worker.start()
    worker.join(timeout=10.0)
    assert not worker.is_alive(), "load_scenario blocked on a FIFO"
    assert isinstance(outcome[0], ScenarioError)
    assert "not a regular file" in str(outcome[0])


def _capture(outcome: list[BaseException], path: Path) -> None:
    try:
        load_scenario(path)
    except BaseException as err:  # the test reads what was raised
        outcome.append(err)


def test_binary_garbage_and_huge_files_are_refused(tmp_path: Path) -> None:
    garbage = tmp_path / "garbage.toml"
    garbage.write_bytes(b'name = "x"\n\xff\xfe\x00\x81')
    with pytest.raises(ScenarioError, match=r"not UTF-8 text \(byte 11\)"):
        load_scenario(garbage)
    huge = tmp_path / "huge.toml"
    huge.write_bytes(b"#" * (MAX_SCENARIO_BYTES + 1))
    with pytest.raises(ScenarioError, match=r"more than 1048576"):
        load_scenario(huge)


@pytest.mark.parametrize("name", ["../../tmp/owned", "a/b", "-dash", "naïve"])
def test_a_name_that_could_steer_a_path_is_refused(tmp_path: Path, name: str) -> None:
    with pytest.raises(ScenarioError, match=r"name: expected an ASCII name"):
        load_scenario(L_SHAPE, [f'name="{name}"'])


def test_the_default_log_stays_one_file_inside_runs() -> None:
    scenario = load_scenario(L_SHAPE)
    odd = scenario.__class__(**{**scenario.__dict__, "name": "../x/y"})
    path = default_log_path(odd, datetime.datetime(2026, 1, 2, 3, 4, 5, tzinfo=datetime.UTC))
    assert path == Path("runs") / "20260102T030405Z-_x_y.mcap"


def test_arrays_nested_too_deeply_are_a_syntax_error_not_a_recursion_error(tmp_path: Path) -> None:
    deep = tmp_path / "deep.toml"
    deep.write_text("x = " + "[" * 100_000)
    with pytest.raises(ScenarioError, match=r"nested too deeply"):
        load_scenario(deep)
    with pytest.raises(ScenarioError, match=r"nests arrays or tables too deeply"):
        load_scenario(L_SHAPE, ["phi.t_max_N=" + "[" * 100_000])


@pytest.mark.parametrize(
    ("override", "field", "expected"),
    [
        ("part.mass_kg=1e308", "part.mass_kg", "a number in [0.001, 1000] [kg]"),
        ("part.mass_kg=1e-300", "part.mass_kg", "a number in [0.001, 1000] [kg]"),  # issue 21: a floor too
        ("robot.radius_m=1e-300", "robot.radius_m", "a number in [1e-05, 1000] [m]"),
        ("robot.radius_m=1e308", "robot.radius_m", "a number in [1e-05, 1000] [m]"),
        ("errors.E_v_m_s=1e9", "errors.E_v_m_s", "a number in [0, 10] [m/s]"),
        ("mechanics.dt_s=1e-300", "mechanics.dt_s", "a number in [0.0001, 1] [s]"),
        ("control.rate_hz=1e9", "control.rate_hz", "a number in [0.1, 1000] [Hz]"),
        ("base.push_force_max_N=1e300", "base.push_force_max_N", "a number in [1e-06, 10000] [N]"),
        ("task.start.x_m=-1e12", "task.start.x_m", "a number in [-1000, 1000] [m]"),
        (f"part.mass_kg={10**400}", "part.mass_kg", "a number in [0.001, 1000] [kg]"),  # beyond any float
    ],
)
def test_every_physical_field_has_a_plausible_range(override: str, field: str, expected: str) -> None:
    """An absurd magnitude is refused by name, with the range, not accepted and blamed on the mechanics later."""
    scenario = SHIPPED_DIR / "assembly.toml"
    with pytest.raises(ScenarioError) as err:
        load_scenario(scenario, [override])
    text = str(err.value)
    assert field in text
    assert expected in text


def test_a_polygon_of_thousands_of_vertices_is_refused_quickly(tmp_path: Path) -> None:
    import math
    import time

    n = 20_000
    ring = ", ".join(f"[{math.cos(-2 * math.pi * k / n):.6f}, {math.sin(-2 * math.pi * k / n):.6f}]" for k in range(n))
    path = tmp_path / "big.toml"
    path.write_text(f'extends = "{L_SHAPE}"\n\n[part]\nvertices_m = [{ring}]\n')
    started = time.perf_counter()
    with pytest.raises(ScenarioError, match=r"part.vertices_m: expected at most 256 vertices"):
        load_scenario(path)
    assert time.perf_counter() - started < 10.0  # the pairwise crossing check alone took minutes
