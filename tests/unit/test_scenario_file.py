"""Scenario files: the shipped one loads; every kind of bad input is named with file, line and field."""

from __future__ import annotations

import ast
import dataclasses
import math
from pathlib import Path
from typing import Any, cast

import pytest

from messages.scenario import MechanicsSpec, PhiSpec, SimCellSpec, field_default
from tandem.config import scenario_file
from tandem.config.scenario_file import ScenarioError, load_scenario, parse_override
from tandem.config.shipped import SHIPPED_DIR
from tests.conftest import SCENARIO

TEXT = SCENARIO.read_text(encoding="utf-8")


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "cell.toml"
    p.write_text(text, encoding="utf-8")
    return p


def line_of(text: str, needle: str) -> int:
    return next(i for i, line in enumerate(text.splitlines(), start=1) if needle in line)


def problems(path: Path, overrides: tuple[str, ...] = ()) -> list[str]:
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, overrides)
    return [str(p) for p in info.value.problems]


def test_shipped_scenario_has_the_papers_numbers() -> None:
    s = load_scenario(SCENARIO)
    assert [p.name for p in s.primitives] == ["x+", "y+", "x-", "y-", "theta+", "theta-"]
    assert s.part.com_m == pytest.approx((0.3875, 0.3875))
    assert s.errors.E_theta_rad == pytest.approx(math.radians(5.0))
    assert s.friction.mu_s_range == (0.06, 0.10)
    assert s.primitive("theta+").robots[0].phi_rad == -0.7


@pytest.mark.parametrize(
    ("old", "new", "field", "expect"),
    [
        ("mass_kg = 2.5", "mass_kg = -2.5", "part.mass_kg", "expected a number in [0.001, 1000] [kg], found -2.5"),
        ("mass_kg = 2.5", 'mass_kg = "heavy"', "part.mass_kg", "found 'heavy'"),
        ("radius_m = 0.15", "radius_m = 0.15\nwheels = 2", "robot.wheels", "<unknown key>"),
        (
            "robot1 = { vertex = 5, s_m = 0.9,",
            "robot1 = { vertex = 9, s_m = 0.9,",
            "primitives[0].robot1.vertex",
            "an integer in [0, 5]",
        ),
        (
            "robot1 = { vertex = 5, s_m = 0.9,",
            "robot1 = { vertex = 5, s_m = 1.2,",
            "primitives[0].robot1.s_m",
            "within edge 5 ([0, 1] m)",
        ),
        ('name = "x+"', 'name = "-x"', "primitives[0].name", "not starting with '-'"),
        ('name = "y+"', 'name = "x+"', "primitives[1].name", "a unique name"),
        ('kind = "rotation"', 'kind = "translation"', "primitives[4].kind", "'rotation'"),
        ("E_theta_deg = 5.0", "E_theta_deg = [5.0]", "errors.E_theta_deg", "a number in [0, 45]"),
        ('eq8_form = "energy"', 'eq8_form = "strict"', "phi.eq8_form", "one of 'printed', 'energy'"),
    ],
)
def test_bad_values_are_reported_with_file_line_and_field(
    tmp_path: Path, old: str, new: str, field: str, expect: str
) -> None:
    assert old in TEXT
    text = TEXT.replace(old, new, 1)
    path = write(tmp_path, text)
    found = problems(path)
    line = TEXT[: TEXT.index(old)].count("\n") + 1 + new.count("\n")
    hits = [p for p in found if f": {field}: " in p]
    assert hits, found
    assert expect in hits[0]
    assert hits[0].startswith(f"{path}:{line}: "), hits[0]


def test_a_non_simple_polygon_is_rejected(tmp_path: Path) -> None:
    text = TEXT.replace(
        "vertices_m = [[0.0, 1.0], [0.4, 1.0], [0.4, 0.4], [1.0, 0.4], [1.0, 0.0], [0.0, 0.0]]",
        "vertices_m = [[0.0, 1.0], [0.4, 1.0], [0.0, 0.0], [1.0, 0.4], [1.0, 0.0], [0.4, 0.4]]",
    )
    found = problems(write(tmp_path, text))
    assert any("part.vertices_m: expected a simple polygon" in p and "crossing" in p for p in found), found


def test_counter_clockwise_vertices_are_rejected(tmp_path: Path) -> None:
    text = TEXT.replace(
        "vertices_m = [[0.0, 1.0], [0.4, 1.0], [0.4, 0.4], [1.0, 0.4], [1.0, 0.0], [0.0, 0.0]]",
        "vertices_m = [[0.0, 0.0], [1.0, 0.0], [1.0, 0.4], [0.4, 0.4], [0.4, 1.0], [0.0, 1.0]]",
    )
    found = problems(write(tmp_path, text))
    assert any("vertices listed clockwise" in p and "<counter-clockwise>" in p for p in found), found


def test_a_com_outside_the_part_is_rejected(tmp_path: Path) -> None:
    text = TEXT.replace("mass_kg = 2.5\n", "mass_kg = 2.5\ncom_m = [0.8, 0.8]\n", 1)
    found = problems(write(tmp_path, text))
    line = line_of(text, "com_m = [0.8, 0.8]")
    assert any(
        p.startswith(f"{tmp_path / 'cell.toml'}:{line}: part.com_m: expected a centre of mass strictly inside")
        for p in found
    ), found


def test_supports_that_do_not_hold_the_com_are_rejected(tmp_path: Path) -> None:
    text = TEXT.replace(
        "nominal_m = [[0.05, 0.95], [0.95, 0.05], [0.05, 0.05]]",
        "nominal_m = [[0.05, 0.95], [0.35, 0.05], [0.05, 0.05]]",
    )
    found = problems(write(tmp_path, text))
    assert any("supports.nominal_m: expected a support triangle holding the COM" in p for p in found), found


def test_every_problem_is_listed_not_only_the_first(tmp_path: Path) -> None:
    text = TEXT.replace("mass_kg = 2.5", "mass_kg = 0").replace("t_max_N = 5.0", "t_max_N = -5.0")
    found = problems(write(tmp_path, text))
    assert any("part.mass_kg" in p for p in found)
    assert any("phi.t_max_N" in p for p in found)


def test_toml_syntax_errors_name_the_line(tmp_path: Path) -> None:
    text = TEXT.replace("mass_kg = 2.5", "mass_kg = = 2.5", 1)
    found = problems(write(tmp_path, text))
    assert found[0].startswith(
        f"{tmp_path / 'cell.toml'}:{line_of(text, 'mass_kg = = 2.5')}: <syntax>: expected valid TOML"
    )


def test_a_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    found = problems(tmp_path / "nope.toml")
    assert "expected a readable TOML file" in found[0]


def test_overrides_are_validated_like_the_file() -> None:
    s = load_scenario(SCENARIO, ("phi.t_max_N=7.5", "primitives[4].distance_m=0.4", 'phi.eq8_form="energy"'))
    assert s.phi.t_max_N == 7.5
    assert s.primitive("theta+").distance_m == 0.4
    assert s.phi.eq8_form == "energy"
    found = problems(SCENARIO, ("phi.t_max_N=-1", "phi.t_maxx=3", "primitives[9].distance_m=1"))
    assert any(p.startswith("--set: phi.t_max_N: expected a number in [1e-06, 10000]") for p in found), found
    assert any(p.startswith("--set: phi.t_maxx: expected a known key") for p in found), found
    assert any("no item [9]" in p for p in found), found


def test_override_values_split_at_the_first_equals_sign() -> None:
    assert parse_override("task.name=a=b") == ("task.name", "a=b")
    assert parse_override("phi.t_max_N=6") == ("phi.t_max_N", 6)
    with pytest.raises(ValueError, match=r"KEY\.PATH=VALUE"):
        parse_override("phi.t_max_N")


def test_the_hardware_example_names_ports_tracker_and_endpoints() -> None:
    hw = load_scenario(SHIPPED_DIR / "lab_hardware.toml").hardware
    assert hw is not None
    assert hw.cell == "lab"
    assert dict(hw.ports) == {"r1": "/dev/ttyUSB0", "r2": "/dev/ttyUSB1"}
    assert hw.listen == ("tcp/0.0.0.0:7447",)
    assert hw.tracker is not None
    assert dict(hw.tracker.bodies) == {"part": "lshape", "r1": "create1", "r2": "create2"}
    assert hw.realtime == 0


def test_a_bad_hardware_section_is_reported_field_by_field(tmp_path: Path) -> None:
    base = SHIPPED_DIR / "assembly.toml"
    text = (
        f'extends = "{base}"\n[hardware]\ncell = "lab/1"\nports = {{ r3 = "/dev/ttyUSB0" }}\nlisten = []\n'
        'realtime = 120\n[hardware.tracker]\nhost = "x"\n'
    )
    found = problems(write(tmp_path, text))
    joined = "\n".join(found)
    assert "hardware.cell: expected one key chunk" in joined
    assert "hardware.ports: expected a table of strings with keys among r1, r2" in joined
    assert "hardware.listen: expected a non-empty list of Zenoh endpoints" in joined
    assert "hardware.tracker.system: expected a string, found <missing>" in joined
    assert "hardware.tracker.bodies: expected a table of cell body = tracker body" in joined
    assert "hardware.realtime: expected an integer in [0, 99], found 120" in joined


# Only what a scenario must say: every other key is left out, so the loader has to supply its default.
MINIMAL = """\
schema_version = 1
name = "minimal"

[part]
vertices_m = [[0.0, 1.0], [0.4, 1.0], [0.4, 0.4], [1.0, 0.4], [1.0, 0.0], [0.0, 0.0]]
mass_kg = 2.5

[robot]
radius_m = 0.15
mass_kg = 8.6

[friction]
mu_s_range = [0.06, 0.10]
mu_s_nominal = 0.08
mu_c_range = [0.58, 0.62]
mu_c_nominal = 0.6

[errors]
E_t_m = 0.02
E_theta_deg = 5.0
E_d_m = 0.03
E_v_m_s = 0.01

[supports]
nominal_m = [[0.05, 0.95], [0.95, 0.05], [0.05, 0.05]]

[phi]
lambda_min_N = 0.05
t_max_N = 5.0
vertex_clearance_m = 0.01

[[primitives]]
name = "x+"
kind = "translation"
distance_m = 1.0
robot1 = { vertex = 5, s_m = 0.9, v_m_s = 0.1, phi_rad = 0.0 }
robot2 = { vertex = 5, s_m = 0.1, v_m_s = 0.1, phi_rad = 0.0 }
"""

# The optional sections, each with only its required keys.
OPTIONAL_SECTIONS = """
[workspace]
bounds_m = [0.0, 0.0, 10.0, 5.0]

[task]
start = { x_m = 2.0, y_m = 2.0, theta_deg = 0.0 }
goal = { x_m = 8.0, y_m = 2.0, theta_deg = 0.0 }
E_p_m = 0.2

[hardware]

[hardware.tracker]
system = "mock"
bodies = { part = "lshape" }
"""


def defaults_not_taken(obj: object, path: str, given: set[str]) -> tuple[list[str], int]:
    """Fields of `obj` (recursively) that have a dataclass default but were loaded as something else.

    Returns the mismatches (`path: loaded … ≠ default …`) and how many fields were compared. Fields in `given`
    (sections the file does write) and fields outside comparison (`source`) are not compared themselves, only
    their fields are.
    """
    bad: list[str] = []
    compared = 0
    for f in dataclasses.fields(cast(Any, obj)):
        value = getattr(obj, f.name)
        where = f"{path}.{f.name}" if path else f.name
        has_default = f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
        if has_default and f.compare and where not in given:
            default = field_default(type(obj), f.name)
            compared += 1
            if value != default or type(value) is not type(default):
                bad.append(f"{where}: loaded {value!r} ≠ default {default!r}")
        children = value if isinstance(value, tuple) else (value,)
        for k, child in enumerate(children):
            if dataclasses.is_dataclass(child) and not isinstance(child, type):
                sub = f"{where}[{k}]" if isinstance(value, tuple) else where
                more, n = defaults_not_taken(child, sub, given)
                bad += more
                compared += n
    return bad, compared


@pytest.mark.parametrize(
    ("extra", "given", "at_least"),
    [
        ("", set(), 50),
        (OPTIONAL_SECTIONS, {"workspace", "task", "hardware", "hardware.tracker"}, 60),
    ],
    ids=["required sections only", "with the optional sections"],
)
def test_every_key_left_out_takes_its_dataclass_default(
    tmp_path: Path, extra: str, given: set[str], at_least: int
) -> None:
    """The loader and `messages.scenario` agree on every default: it has none of its own."""
    s = load_scenario(write(tmp_path, MINIMAL + extra))
    bad, compared = defaults_not_taken(s, "", given)
    assert bad == []
    assert compared >= at_least  # the walk reached every section (58 fields without the optional ones)


def test_some_defaults_by_their_numbers(tmp_path: Path) -> None:
    s = load_scenario(write(tmp_path, MINIMAL + OPTIONAL_SECTIONS))
    assert (s.mechanics.dt_s, s.mechanics.g_m_s2, s.mechanics.contact_gap_m, s.mechanics.smoothing) == (
        0.05,
        9.81,
        0.005,
        1e-5,
    )
    assert s.tracking.heading_tolerance_rad == math.radians(6.0)  # exactly: not through degrees and back
    assert s.task is not None
    assert s.task.goal_tolerance_rad == math.radians(5.0)
    assert s.hardware is not None
    assert s.hardware.tracker is not None
    assert s.hardware.tracker.host == "localhost"


def test_a_left_out_ratchet_is_the_scenarios_own_e_d(tmp_path: Path) -> None:
    """Δd is the one default without a dataclass value: it is the file's `errors.E_d_m`."""
    assert load_scenario(write(tmp_path, MINIMAL)).bounds.ratchet_m == 0.03
    text = MINIMAL.replace("E_d_m = 0.03", "E_d_m = 0.05")
    assert load_scenario(write(tmp_path, text)).bounds.ratchet_m == 0.05


def test_the_loader_writes_no_default_of_its_own() -> None:
    """No `default=<literal>` in the loader: a default written there could drift from the dataclass's."""
    source = Path(scenario_file.__file__)
    literals = [
        f"{source}:{node.lineno}: default={ast.unparse(kw.value)}"
        for node in ast.walk(ast.parse(source.read_text(encoding="utf-8")))
        if isinstance(node, ast.Call)
        for kw in node.keywords
        if kw.arg == "default" and isinstance(kw.value, ast.Constant | ast.UnaryOp)
    ]
    assert literals == []


def test_field_default_refuses_a_field_without_one() -> None:
    assert field_default(MechanicsSpec, "smoothing") == 1e-5
    with pytest.raises(TypeError, match=r"PhiSpec\.t_max_N has no default"):
        field_default(PhiSpec, "t_max_N")


@pytest.mark.parametrize(
    ("ids", "found"),
    [('["r1"]', "['r1']"), ('["a", "a"]', "['a', 'a']"), ('["a", "part"]', "['a', 'part']"),
     ('["a", "sim"]', "['a', 'sim']"), ('["a", "b/c"]', "['a', 'b/c']"), ('["a", 2]', "['a', 2]")],
)  # fmt: skip
def test_robot_ids_must_be_two_different_key_chunks_of_no_other_process(ids: str, found: str) -> None:
    got = problems(SCENARIO, (f"robot.ids={ids}",))
    assert any("robot.ids: expected two different names" in p and p.endswith(f"found {found}") for p in got), got


def test_robot_ids_name_the_team_everywhere() -> None:
    s = load_scenario(SCENARIO, ('robot.ids=["left", "right"]',))
    assert s.robot_ids == ("left", "right")
    assert s.bodies == ("part", "left", "right")
    assert load_scenario(SCENARIO).robot_ids == ("r1", "r2")


def _one_primitive(tmp_path: Path, kind: str, v1: float, v2: float, phi2: float = 0.0) -> Path:
    return write(
        tmp_path,
        f'extends = "{SHIPPED_DIR / "l_shape.toml"}"\n\n[[primitives]]\nname = "p"\nkind = "{kind}"\n'
        f"distance_m = 0.2\nrobot1 = {{ vertex = 5, s_m = 0.9, v_m_s = {v1}, phi_rad = 0.0 }}\n"
        f"robot2 = {{ vertex = 5, s_m = 0.1, v_m_s = {v2}, phi_rad = {phi2} }}\n",
    )


def test_a_robot_may_hold_still_and_speeds_may_differ_but_a_translation_is_one_motion(tmp_path: Path) -> None:
    # One edge pushed at two speeds turns the part; a robot of speed 0 is a pivot's fence.
    assert load_scenario(_one_primitive(tmp_path, "rotation", 0.1, 0.05)).primitive("p").robots[1].v_m_s == 0.05
    assert load_scenario(_one_primitive(tmp_path, "rotation", 0.1, 0.0)).primitive("p").robots[1].v_m_s == 0.0
    (bad,) = problems(_one_primitive(tmp_path, "translation", 0.1, 0.05))
    assert "primitives[0].kind" in bad
    assert "headings or speeds differ" in bad
    (same,) = problems(_one_primitive(tmp_path, "rotation", 0.1, 0.1))
    assert "same speed" in same
    stopped = problems(_one_primitive(tmp_path, "rotation", 0.0, 0.0, 0.2))
    assert any("primitives[0].robot2.v_m_s" in p and "at least one of the two robots" in p for p in stopped)
    negative = problems(_one_primitive(tmp_path, "rotation", 0.1, -0.1))
    assert any("primitives[0].robot2.v_m_s" in p for p in negative)


def test_the_heading_bias_pushes_are_read_and_checked() -> None:
    assert load_scenario(SCENARIO).tracking.heading_bias_pushes == 2
    assert load_scenario(SCENARIO, ("tracking.heading_bias_pushes=0",)).tracking.heading_bias_pushes == 0
    found = problems(SCENARIO, ("tracking.heading_bias_pushes=-1",))
    assert any(p.startswith("--set: tracking.heading_bias_pushes: expected an integer") for p in found), found


def test_the_sim_cells_errors_are_read_in_their_units_and_checked() -> None:
    assert load_scenario(SCENARIO).sim_cell == SimCellSpec()
    sc = load_scenario(SCENARIO, ("sim_cell.wheel_scale_max=0.03", "sim_cell.marker_heading_max_deg=2"))
    assert sc.sim_cell.wheel_scale_max == 0.03
    assert sc.sim_cell.marker_heading_max_rad == math.radians(2.0)
    found = problems(SCENARIO, ("sim_cell.jitter_s=-0.01", "sim_cell.wheel_base_eror_max=0.1"))
    assert any(p.startswith("--set: sim_cell.jitter_s: expected") for p in found), found
    assert any("sim_cell.wheel_base_eror_max" in p for p in found), found


def test_a_calibration_is_read_per_body_and_checked() -> None:
    sc = load_scenario(SCENARIO, ("calibration.r2.left_scale=1.02", "calibration.r2.marker_theta_deg=-2"))
    assert sc.calibration_of("r2").left_scale == 1.02
    assert sc.calibration_of("r2").marker[2] == math.radians(-2.0)
    assert sc.calibration_of("r2").wheel_base_m is None
    assert sc.calibration_of("r1").left_scale == 1.0
    found = problems(
        SCENARIO, ("calibration.r9.left_scale=1.0", "calibration.r1.left_scale=3", "calibration.part.left_scale=1")
    )
    assert any("calibration.r9: expected a body of the scenario (part, r1, r2)" in p for p in found), found
    assert any(p.startswith("--set: calibration.r1.left_scale: expected") for p in found), found
    assert any("calibration.part.left_scale" in p for p in found), found
