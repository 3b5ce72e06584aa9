"""`tandem contact` input: every class of bad input is refused with the field and line, never solved."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tandem.config.contact_input import read_contact_input
from tandem.config.rules import MAX_POLYGON_VERTICES, polygon_problem
from tandem.errors import InputError, UsageError
from tests.conftest import REPO

GOOD = json.loads((REPO / "tests" / "data" / "theta_plus_three_solutions.json").read_text())


def _write(tmp_path: Path, changes: dict[str, Any]) -> Path:
    cfg = json.loads(json.dumps(GOOD))
    for key, value in changes.items():
        if key.startswith("robots."):
            j, field = key.split(".")[1:]
            cfg["robots"][int(j)][field] = value
        else:
            cfg[key] = value
    path = tmp_path / "in.json"
    path.write_text(json.dumps(cfg, indent=2))
    return path


def test_the_recorded_state_reads(tmp_path: Path) -> None:
    cfg = read_contact_input(_write(tmp_path, {}))
    assert cfg.polygon.shape[1] == 2


@pytest.mark.parametrize(
    ("changes", "field", "expected"),
    [
        ({"mass_kg": "3.0"}, "mass_kg", "a number in [0.001, 1000] [kg]"),
        ({"mass_kg": 1e308}, "mass_kg", "a number in [0.001, 1000] [kg]"),
        ({"mass_kg": 10**400}, "mass_kg", "a number in [0.001, 1000] [kg]"),
        ({"pose": [10**400, 0, 0]}, "pose", "an array of 3 finite numbers"),
        ({"robot_radius_m": 1e9}, "robot_radius_m", "a number in [1e-05, 10] [m]"),
        ({"mu_c": True}, "mu_c", "a number in [0, 10]"),
        ({"pose": ["0", "0", "0"]}, "pose", "an array of 3 finite numbers"),
        ({"supports": [["0.1", 0.0], [0.0, 0.1], [-0.1, -0.1]]}, "supports", "an array of 3 × 2 finite numbers"),
        ({"robots.0.velocity": [1e6, 0.0]}, "robots[0].velocity", "magnitude ≤ 10"),
        ({"robots.1.center": [[0.0, 0.0]]}, "robots[1].center", "an array of 2 finite numbers"),
        ({"polygon": [[0, 0], [1, 1], [1, 0], [0, 1]]}, "polygon", "a simple polygon"),
        ({"polygon": [[0, 0], [1e9, 0], [0, 1]]}, "polygon", "magnitude ≤ 100"),
        ({"dt_s": 1e12}, "dt_s", "a number in [0.0001, 1] [s]"),
    ],
)
def test_bad_values_are_refused_by_name(tmp_path: Path, changes: dict[str, Any], field: str, expected: str) -> None:
    path = _write(tmp_path, changes)
    with pytest.raises(UsageError) as err:
        read_contact_input(path)
    text = str(err.value)
    assert f": {field}: expected" in text
    assert expected in text
    assert text.startswith(f"{path}:")  # file and line


def test_a_robot_overlapping_the_part_is_refused_not_solved(tmp_path: Path) -> None:
    """An overlap is a broken state: today's "solution" with exit 0 was the solver's answer to a wrong question."""
    cfg = read_contact_input(_write(tmp_path, {}))
    pose = cfg.pose
    inside = [float(pose[0]), float(pose[1])]  # the part's COM: a robot centred on it is inside the part
    with pytest.raises(UsageError, match=r"robots\[0\]\.center: expected a robot disk outside the part"):
        read_contact_input(_write(tmp_path, {"robots.0.center": inside}))
    # 2 cm into the part along the contact normal: over the 5 mm contact gap.
    c = cfg.centres[1]
    towards = [float(pose[0]) - c[0], float(pose[1]) - c[1]]
    norm = math.hypot(*towards)
    deeper = [float(c[0] + 0.02 * towards[0] / norm), float(c[1] + 0.02 * towards[1] / norm)]
    with pytest.raises(UsageError, match=r"overlaps the part by"):
        read_contact_input(_write(tmp_path, {"robots.1.center": deeper}))


def test_a_polygon_of_thousands_of_vertices_is_refused_at_once(tmp_path: Path) -> None:
    n = 5000
    ring = [[math.cos(2 * math.pi * k / n), math.sin(2 * math.pi * k / n)] for k in range(n)]
    path = _write(tmp_path, {"polygon": ring})
    started = time.perf_counter()
    with pytest.raises(UsageError, match=rf"polygon: expected at most {MAX_POLYGON_VERTICES} vertices"):
        read_contact_input(path)
    assert time.perf_counter() - started < 5.0  # was quadratic: minutes; the margin covers a host stall


def test_the_largest_allowed_polygon_is_checked_quickly(tmp_path: Path) -> None:
    """At the cap the simplicity check is shapely's sweep, not the quadratic edge-pair loop."""
    n = MAX_POLYGON_VERTICES
    ring = [[0.3 * math.cos(-2 * math.pi * k / n), 0.3 * math.sin(-2 * math.pi * k / n)] for k in range(n)]
    path = _write(tmp_path, {"polygon": ring, "robots.0.center": [2.0, 0.0], "robots.1.center": [-2.0, 0.0]})
    started = time.perf_counter()
    cfg = read_contact_input(path)
    assert cfg.polygon.shape == (n, 2)
    assert time.perf_counter() - started < 5.0


def _raw(tmp_path: Path, data: bytes) -> Path:
    path = tmp_path / "raw.json"
    path.write_bytes(data)
    return path


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b'{"mass_kg": ' + b"9" * 5000 + b"}", "a number it cannot read"),  # past Python's int-digits limit
        (b'{"polygon": "\xff\xfe"}', "bytes that are not UTF-8"),
        (b"[" * 100_000 + b"]" * 100_000, "nested too deeply"),
        (b" " * (2 << 20), "more than 1048576"),
    ],
    ids=["5000-digit integer", "undecodable bytes", "arrays nested 100k deep", "2 MiB of spaces"],
)
def test_hostile_files_are_refused_with_the_reason_not_a_traceback(tmp_path: Path, data: bytes, reason: str) -> None:
    """Issue 21 §3: what the scenario reader refuses cleanly, the contact reader refuses cleanly too."""
    with pytest.raises(InputError, match=reason):
        read_contact_input(_raw(tmp_path, data))


def test_two_robots_at_the_same_place_are_refused(tmp_path: Path) -> None:
    centre = GOOD["robots"][0]["center"]
    with pytest.raises(InputError, match=r"robots\[1\]\.center: expected two robot disks that do not overlap"):
        read_contact_input(_write(tmp_path, {"robots.1.center": centre}))


def test_a_vanishing_step_or_mass_is_refused_like_in_a_scenario(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"dt_s: expected a number in \[0\.0001, 1\] \[s\], found 1e-300"):
        read_contact_input(_write(tmp_path, {"dt_s": 1e-300}))
    with pytest.raises(InputError, match=r"mass_kg: expected a number in \[0\.001, 1000\] \[kg\], found 1e-300"):
        read_contact_input(_write(tmp_path, {"mass_kg": 1e-300}))


def test_a_counter_clockwise_polygon_is_refused_as_the_scenario_loader_refuses_it(tmp_path: Path) -> None:
    """One rule for both readers: a part is listed clockwise, never silently reversed (its edges are reported)."""
    ccw = list(reversed(GOOD["polygon"]))
    with pytest.raises(InputError, match=r"polygon: expected vertices listed clockwise.*counter-clockwise"):
        read_contact_input(_write(tmp_path, {"polygon": ccw}))
    assert polygon_problem(ccw) == polygon_problem(np.array(ccw))
    assert polygon_problem(ccw, clockwise=False) is None  # an obstacle may go either way
