"""The `tandem contact` input: one quasi-static contact configuration as a JSON object, read and checked.

Input (JSON object; units SI, angles rad):

    polygon         [[x, y], ...]   part polygon [m; body frame, COM at the origin], listed clockwise
    pose            [x, y, theta]   part pose in the world [m, m, rad]
    supports        [[x, y] × 3]    support points [m; body frame]
    mass_kg         number          part mass
    mu_s, mu_c      number          part–floor and robot–part friction coefficients
    robot_radius_m  number          robot disk radius
    robots          [{"center": [x, y], "velocity": [vx, vy]} × 2]   [m; m/s; world frame]
    optional: g_m_s2, contact_gap_m, smoothing (absent: the scenario's [mechanics] values),
              dt_s (absent: no gap/h term)

The checks are the scenario loader's (`rules`): the same magnitudes, the same polygon rules. Hostile files
(not UTF-8, integers of thousands of digits, arrays nested past the parser's depth, megabytes) are refused
with the reason, never a traceback.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from geometry.linalg import F64
from geometry.se2 import transform_points
from messages.scenario import MechanicsSpec
from sim_backend.mechanics.contact_problem import ContactGeometry, build_problem, contact_geometry
from sim_backend.mechanics.contact_types import ContactProblem
from sim_backend.mechanics.support_friction import SupportError, support_loads_checked
from tandem.config.rules import (
    MAX_POLYGON_VERTICES,
    as_number,
    bounds,
    number_ok,
    polygon_problem,
    range_text,
    shortened,
)
from tandem.errors import InputError

MAX_INPUT_BYTES = 1 << 20
"""A contact configuration is a few hundred bytes: anything larger than 1 MiB is refused unread."""

KNOWN_KEYS = frozenset(
    {
        "polygon",
        "pose",
        "supports",
        "mass_kg",
        "mu_s",
        "mu_c",
        "robot_radius_m",
        "robots",
        "g_m_s2",
        "contact_gap_m",
        "smoothing",
        "dt_s",
    }
)


@dataclass(frozen=True)
class ContactInput:
    """A validated `tandem contact` configuration (arrays as in the input, SI units)."""

    polygon: F64
    pose: F64
    supports: F64
    mass_kg: float
    mu_s: float
    mu_c: float
    robot_radius_m: float
    centres: F64
    velocities: F64
    g_m_s2: float
    contact_gap_m: float
    smoothing: float
    dt_s: float | None


class _Reader:
    def __init__(self, path: str, text: str) -> None:
        self.path = path
        self.text = text

    def fail(self, field: str, expected: str, found: object) -> InputError:
        key = field.rsplit(".", maxsplit=1)[-1].split("[", maxsplit=1)[0]
        match = re.search(rf'"{re.escape(key)}"\s*:', self.text)
        line = self.text.count("\n", 0, match.start()) + 1 if match else None
        where = f"{self.path}:{line}" if line else self.path
        return InputError(f"{where}: {field}: expected {expected}, found {shortened(repr(found), 80)}")

    def number(
        self,
        obj: dict[str, Any],
        key: str,
        *,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
        unit: str = "",
    ) -> float:
        """A number in the field's range, tightened by the unit's rules (`rules.bounds`)."""
        low, high, low_open = bounds(lo, hi, lo_open, unit)
        value = obj.get(key)
        x = as_number(value)
        if x is None or not number_ok(x, low, high, low_open):
            raise self.fail(key, range_text(low, high, unit, low_open), value)
        return x

    def array(self, value: object, field: str, shape: tuple[int | None, ...], *, unit: str = "m") -> F64:
        low, high, _ = bounds(None, None, False, unit)
        dims = " × ".join("n" if s is None else str(s) for s in shape)
        expected = f"an array of {dims} finite numbers of magnitude ≤ {high:g}"
        # Numbers only: numpy would read ["1", "2"] as floats, and a string is no coordinate.
        if not _numbers_only(value, len(shape)):
            raise self.fail(field, expected, value)
        try:
            arr = np.array(value, dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            arr = np.zeros(0)
        good = arr.ndim == len(shape) and all(s is None or s == n for s, n in zip(shape, arr.shape, strict=False))
        if not good or not np.all(np.isfinite(arr)) or np.any(arr < low) or np.any(arr > high):
            raise self.fail(field, expected, value)
        return arr


def _numbers_only(value: object, depth: int) -> bool:
    """`value` is a list nested `depth` deep whose leaves are ints or floats (never bools or strings)."""
    if depth == 0:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if not isinstance(value, list) or len(value) > MAX_POLYGON_VERTICES:
        return False
    return all(_numbers_only(v, depth - 1) for v in value)


def _load_json(path: Path) -> tuple[object, str]:
    """The parsed file and its text; every way a file can fail to be JSON is an `InputError` with the reason."""

    def refuse(found: str) -> InputError:
        return InputError(f"{path}: expected a JSON object in a UTF-8 text file, found {found}")

    try:
        if path.stat().st_size > MAX_INPUT_BYTES:
            raise refuse(f"{path.stat().st_size} bytes, more than {MAX_INPUT_BYTES}")
        text = path.read_bytes().decode("utf-8")
    except OSError as err:
        msg = f"{path}: cannot read: {err.strerror}"
        raise InputError(msg) from err
    except UnicodeDecodeError as err:
        raise refuse(f"bytes that are not UTF-8 (at byte {err.start})") from err
    try:
        return json.loads(text), text
    except json.JSONDecodeError as err:
        msg = f"{path}:{err.lineno}: invalid JSON: {err.msg}"
        raise InputError(msg) from err
    except RecursionError as err:  # the decoder recurses once per nesting level
        raise refuse("arrays or objects nested too deeply") from err
    except ValueError as err:  # Python's limit on the digits of an integer it converts
        raise refuse(f"a number it cannot read ({err})") from err


def read_contact_input(path: Path, mechanics: MechanicsSpec | None = None) -> ContactInput:
    """Parse and validate a `tandem contact` input file.

    Args:
        path: the JSON file.
        mechanics: where `g_m_s2`, `contact_gap_m` and `smoothing` come from when the file leaves them out
            (the command passes its scenario's; default: the `MechanicsSpec` defaults).

    Raises:
        InputError: unreadable file, not JSON, or a field that is missing or wrong (the message names the file,
            line, field, what was expected and what was found).
    """
    data, text = _load_json(path)
    r = _Reader(str(path), text)
    if not isinstance(data, dict):
        raise r.fail("<top>", "a JSON object", type(data).__name__)
    for key in data:
        if key not in KNOWN_KEYS:
            raise r.fail(key, "a known key (" + ", ".join(sorted(KNOWN_KEYS)) + ")", "<unknown key>")
    raw_polygon = data.get("polygon")
    if isinstance(raw_polygon, list) and len(raw_polygon) > MAX_POLYGON_VERTICES:
        raise r.fail("polygon", f"at most {MAX_POLYGON_VERTICES} vertices", f"<{len(raw_polygon)} vertices>")
    polygon = r.array(raw_polygon, "polygon", (None, 2))
    problem = polygon_problem(polygon)
    if problem is not None:
        raise r.fail("polygon", *problem)
    pose = r.array(data.get("pose"), "pose", (3,))
    supports = r.array(data.get("supports"), "supports", (3, 2))
    mass = r.number(data, "mass_kg", lo=0.0, lo_open=True, unit="kg")
    mu_s = r.number(data, "mu_s", lo=0.0, lo_open=True, hi=10.0)
    mu_c = r.number(data, "mu_c", lo=0.0, hi=10.0)  # 0: a frictionless pusher
    radius = r.number(data, "robot_radius_m", lo=0.0, lo_open=True, hi=10.0, unit="m")
    robots = data.get("robots")
    if not isinstance(robots, list) or len(robots) != 2 or not all(isinstance(x, dict) for x in robots):
        raise r.fail("robots", 'two objects {"center": [x, y], "velocity": [vx, vy]}', robots)
    centres = np.array([r.array(rb.get("center"), f"robots[{i}].center", (2,)) for i, rb in enumerate(robots)])
    velocities = np.array(
        [r.array(rb.get("velocity"), f"robots[{i}].velocity", (2,), unit="m/s") for i, rb in enumerate(robots)]
    )
    m = mechanics or MechanicsSpec()
    g = r.number(data, "g_m_s2", lo=0.0, lo_open=True, hi=100.0, unit="m/s²") if "g_m_s2" in data else m.g_m_s2
    # A gap of 0: only touching robots are contacts.
    gap = r.number(data, "contact_gap_m", lo=0.0, hi=1.0, unit="m") if "contact_gap_m" in data else m.contact_gap_m
    smoothing = r.number(data, "smoothing", lo=0.0, lo_open=True, hi=1e-2) if "smoothing" in data else m.smoothing
    dt = r.number(data, "dt_s", lo=0.0, lo_open=True, hi=1.0, unit="s") if data.get("dt_s") is not None else None
    _refuse_overlap(r, polygon, pose, centres, radius, gap)
    try:
        support_loads_checked(supports, mass * g)
    except SupportError as err:
        raise r.fail("supports", "three non-collinear points around the COM (the body-frame origin)", str(err)) from err
    return ContactInput(polygon, pose, supports, mass, mu_s, mu_c, radius, centres, velocities, g, gap, smoothing, dt)


def _refuse_overlap(r: _Reader, polygon: F64, pose: F64, centres: F64, radius: float, gap: float) -> None:
    """A robot disk that overlaps the part, or the other robot, by more than the contact gap is a broken state."""
    import shapely

    part = shapely.Polygon(transform_points(pose, polygon))
    for j, centre in enumerate(centres):
        point = shapely.Point(float(centre[0]), float(centre[1]))
        inside = part.contains(point)
        depth = radius + (part.exterior.distance(point) if inside else -part.distance(point))
        if inside or depth > max(gap, 1e-9):
            where = "its centre is inside the part" if inside else f"it overlaps the part by {depth * 100:.2f} cm"
            raise r.fail(f"robots[{j}].center", "a robot disk outside the part (touching at most)", where)
    apart = float(np.hypot(*(centres[1] - centres[0])))
    if apart < 2.0 * radius:
        found = f"robots {apart * 100:.2f} cm apart, less than two radii ({2 * radius * 100:.2f} cm)"
        raise r.fail("robots[1].center", "two robot disks that do not overlap each other", found)


def build_contact_problem(cfg: ContactInput) -> tuple[ContactProblem, ContactGeometry]:
    """The solver's problem (and contact geometry) for a validated configuration."""
    pose = cfg.pose[None]
    geometry = contact_geometry(pose, cfg.polygon, cfg.centres[None], cfg.robot_radius_m)
    loads = support_loads_checked(cfg.supports, cfg.mass_kg * cfg.g_m_s2)
    problem = build_problem(
        pose,
        geometry,
        cfg.velocities[None],
        cfg.supports[None],
        (cfg.mu_s * loads)[None],
        np.array([cfg.mu_c]),
        contact_gap_m=cfg.contact_gap_m,
        smoothing=cfg.smoothing,
        length_scale_m=float(np.max(np.hypot(cfg.polygon[:, 0], cfg.polygon[:, 1]))),
        dt_s=cfg.dt_s,
    )
    return problem, geometry
