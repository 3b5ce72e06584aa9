"""`tandem contact FILE.json [--scenario FILE]`: every solution of one quasi-static contact configuration.

Input (JSON object; units SI, angles rad):

    polygon         [[x, y], ...]   part polygon [m; body frame, COM at the origin], either orientation
    pose            [x, y, theta]   part pose in the world [m, m, rad]
    supports        [[x, y] × 3]    support points [m; body frame]
    mass_kg         number          part mass
    mu_s, mu_c      number          part–floor and robot–part friction coefficients
    robot_radius_m  number          robot disk radius
    robots          [{"center": [x, y], "velocity": [vx, vy]} × 2]   [m; m/s; world frame]
    optional: g_m_s2, contact_gap_m, smoothing (absent: the scenario's [mechanics] values, `--scenario`),
              dt_s (absent: no gap/h term)
"""

from __future__ import annotations

import argparse
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from geometry.linalg import F64
from geometry.polygon import signed_area
from messages.scenario import MechanicsSpec
from sim_backend.mechanics.compiled_solver import solve_contacts_compiled
from sim_backend.mechanics.contact_problem import ContactGeometry, build_problem, contact_geometry
from sim_backend.mechanics.contact_solver import ContactProblem
from sim_backend.mechanics.support_friction import SupportError, support_loads_checked
from tandem.cli.options import add_json_option, add_scenario_options, emit_json, existing_file, scenario_from_args
from tandem.errors import UsageError

_KNOWN = {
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


@dataclass(frozen=True)
class ContactInput:
    """A validated `tandem contact` configuration (arrays as in the input)."""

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

    def fail(self, field: str, expected: str, found: object) -> UsageError:
        key = field.rsplit(".", maxsplit=1)[-1].split("[", maxsplit=1)[0]
        match = re.search(rf'"{re.escape(key)}"\s*:', self.text)
        line = self.text.count("\n", 0, match.start()) + 1 if match else None
        where = f"{self.path}:{line}" if line else self.path
        return UsageError(f"{where}: {field}: expected {expected}, found {found!r}")

    def number(
        self,
        obj: dict[str, Any],
        key: str,
        *,
        lo: float | None = None,
        positive: bool = False,
        hi: float | None = None,
        unit: str = "",
    ) -> float:
        value = obj.get(key)
        try:
            x = float(value) if isinstance(value, int | float) and not isinstance(value, bool) else math.nan
        except OverflowError:  # a JSON integer beyond any float
            x = math.inf
        ok = math.isfinite(x) and not (positive and x <= 0.0) and not (lo is not None and x < lo)
        ok = ok and not (hi is not None and x > hi)
        if not ok:
            u = f" [{unit}]" if unit else ""
            if hi is not None:
                what = f"a number in {'(0' if positive else f'[{lo if lo is not None else -hi:g}'}, {hi:g}]{u}"
            else:
                what = "a number > 0" if positive else (f"a number ≥ {lo:g}" if lo is not None else "a number")
                what += u
            raise self.fail(key, what, _short(value))
        return x

    def array(self, value: object, field: str, shape: tuple[int | None, ...], *, limit: float = 1e3) -> F64:
        dims = " × ".join("n" if s is None else str(s) for s in shape)
        expected = f"an array of {dims} finite numbers of magnitude ≤ {limit:g}"
        # Numbers only: numpy would read ["1", "2"] as floats, and a string is no coordinate.
        if not _numbers_only(value, len(shape)):
            raise self.fail(field, expected, _short(value))
        try:
            arr = np.array(value, dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            arr = np.zeros(0)
        good = arr.ndim == len(shape) and all(s is None or s == n for s, n in zip(shape, arr.shape, strict=False))
        if not good or not np.all(np.isfinite(arr)) or np.any(np.abs(arr) > limit):
            raise self.fail(field, expected, _short(value))
        return arr


def _numbers_only(value: object, depth: int) -> bool:
    """`value` is a list nested `depth` deep whose leaves are ints or floats (never bools or strings)."""
    if depth == 0:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if not isinstance(value, list) or len(value) > MAX_POLYGON_VERTICES:
        return False
    return all(_numbers_only(v, depth - 1) for v in value)


def _short(value: object, limit: int = 80) -> object:
    """`value`, or its text cut to `limit` characters for an error message (a 5000-vertex polygon is not shown)."""
    text = repr(value)
    return value if len(text) <= limit else text[: limit - 1] + "…"


MAX_POLYGON_VERTICES = 256
"""The most vertices a part polygon may have: far more than any pushed part needs, few enough to check quickly."""


def read_contact_input(path: Path, mechanics: MechanicsSpec | None = None) -> ContactInput:
    """Parse and validate a `tandem contact` input file.

    Args:
        path: the JSON file.
        mechanics: where `g_m_s2`, `contact_gap_m` and `smoothing` come from when the file leaves them out
            (the command passes its scenario's; default: the `MechanicsSpec` defaults).

    Raises:
        UsageError: unreadable file, invalid JSON, or a field that is missing or wrong (the message names the
            file, line, field, what was expected and what was found).
    """
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        msg = f"{path}: cannot read: {err.strerror}"
        raise UsageError(msg) from err
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        msg = f"{path}:{err.lineno}: invalid JSON: {err.msg}"
        raise UsageError(msg) from err
    r = _Reader(str(path), text)
    if not isinstance(data, dict):
        raise r.fail("<top>", "a JSON object", type(data).__name__)
    for key in data:
        if key not in _KNOWN:
            raise r.fail(key, "a known key (" + ", ".join(sorted(_KNOWN)) + ")", "<unknown key>")
    raw_polygon = data.get("polygon")
    if isinstance(raw_polygon, list) and len(raw_polygon) > MAX_POLYGON_VERTICES:
        raise r.fail("polygon", f"at most {MAX_POLYGON_VERTICES} vertices", f"{len(raw_polygon)} vertices")
    polygon = r.array(raw_polygon, "polygon", (None, 2), limit=100.0)
    if len(polygon) < 3 or not is_simple_polygon(polygon) or signed_area(polygon) == 0.0:
        raise r.fail("polygon", "a simple polygon of at least 3 vertices", _short(raw_polygon))
    if signed_area(polygon) > 0.0:
        polygon = polygon[::-1].copy()  # the solver's normals follow from geometry; keep Tandem's clockwise order
    pose = r.array(data.get("pose"), "pose", (3,))
    supports = r.array(data.get("supports"), "supports", (3, 2), limit=100.0)
    mass = r.number(data, "mass_kg", positive=True, hi=1000.0, unit="kg")
    mu_s = r.number(data, "mu_s", positive=True, hi=10.0)
    mu_c = r.number(data, "mu_c", lo=0.0, hi=10.0)
    radius = r.number(data, "robot_radius_m", positive=True, hi=10.0, unit="m")
    robots = data.get("robots")
    if not isinstance(robots, list) or len(robots) != 2 or not all(isinstance(x, dict) for x in robots):
        raise r.fail("robots", 'two objects {"center": [x, y], "velocity": [vx, vy]}', robots)
    centres = np.array([r.array(rb.get("center"), f"robots[{i}].center", (2,)) for i, rb in enumerate(robots)])
    velocities = np.array(
        [r.array(rb.get("velocity"), f"robots[{i}].velocity", (2,), limit=10.0) for i, rb in enumerate(robots)]
    )
    m = mechanics or MechanicsSpec()
    g = r.number(data, "g_m_s2", positive=True, hi=100.0, unit="m/s²") if "g_m_s2" in data else m.g_m_s2
    gap = r.number(data, "contact_gap_m", lo=0.0, hi=1.0, unit="m") if "contact_gap_m" in data else m.contact_gap_m
    smoothing = r.number(data, "smoothing", positive=True, hi=1e-2) if "smoothing" in data else m.smoothing
    dt = r.number(data, "dt_s", positive=True, hi=1.0, unit="s") if data.get("dt_s") is not None else None
    _refuse_overlap(r, polygon, pose, centres, radius, gap)
    try:
        support_loads_checked(supports, mass * g)
    except SupportError as err:
        raise r.fail("supports", "three non-collinear points around the COM (the body-frame origin)", str(err)) from err
    return ContactInput(polygon, pose, supports, mass, mu_s, mu_c, radius, centres, velocities, g, gap, smoothing, dt)


def is_simple_polygon(vertices: F64) -> bool:
    """No repeated vertex and no two edges crossing (shapely's sweep: fast for any size)."""
    import shapely

    n = len(vertices)
    if any(np.allclose(vertices[k], vertices[(k + 1) % n]) for k in range(n)):
        return False
    ring = shapely.LinearRing(vertices)
    return bool(ring.is_simple)


def _refuse_overlap(r: _Reader, polygon: F64, pose: F64, centres: F64, radius: float, gap: float) -> None:
    """A robot disk that overlaps the part by more than the contact gap is a broken state, not a contact."""
    import shapely

    c, s_ = math.cos(pose[2]), math.sin(pose[2])
    world = polygon @ np.array([[c, s_], [-s_, c]]) + pose[:2]
    part = shapely.Polygon(world)
    for j, centre in enumerate(centres):
        point = shapely.Point(float(centre[0]), float(centre[1]))
        inside = part.contains(point)
        depth = radius + (part.exterior.distance(point) if inside else -part.distance(point))
        if inside or depth > max(gap, 1e-9):
            where = "its centre is inside the part" if inside else f"it overlaps the part by {depth * 100:.2f} cm"
            raise r.fail(f"robots[{j}].center", "a robot disk outside the part (touching at most)", where)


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


def solve_input(cfg: ContactInput) -> dict[str, Any]:
    """Every solution of the configuration, as the `--json` object."""
    problem, geometry = build_contact_problem(cfg)
    solutions = solve_contacts_compiled(problem)
    out = []
    for s in solutions.solutions(0):
        out.append(
            {
                "twist": list(s.twist),
                "lambda_n": list(s.lambda_n),
                "lambda_t": list(s.lambda_t),
                "modes": [m.label for m in s.modes],
                "indeterminate": s.indeterminate,
                "lambda_n_range": [list(r) for r in s.lambda_n_range],
                "force_max": list(s.force_max),
            }
        )
    contacts = [
        {
            "gap_m": float(geometry.gap[0, j]),
            "point": geometry.point[0, j].tolist(),
            "normal": geometry.normal[0, j].tolist(),
            "edge": int(geometry.edge[0, j]),
            "active": bool(problem.active[0, j]),
        }
        for j in range(2)
    ]
    return {
        "solutions": out,
        "count": len(out),
        "truncated": bool(solutions.truncated[0]),
        "contacts": contacts,
    }


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `tandem contact`."""
    p = sub.add_parser("contact", help="solve one contact configuration (JSON) and print every solution")
    p.add_argument(
        "file",
        type=existing_file,
        metavar="FILE.json",
        help="configuration file (JSON; format in the README and `tandem contact --help`); g_m_s2, contact_gap_m "
        "and smoothing left out of it are the scenario's [mechanics] values",
    )
    add_scenario_options(p, set_example="mechanics.g_m_s2=9.8")
    add_json_option(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Solve and print; exit 0 (also when there is no solution: that is a result)."""
    cfg = read_contact_input(Path(args.file), scenario_from_args(args).mechanics)
    result = solve_input(cfg)
    if not args.json:
        print(f"{result['count']} solution(s)")
        for k, s in enumerate(result["solutions"]):
            tw = s["twist"]
            print(
                f"  [{k}] modes {s['modes'][0]}/{s['modes'][1]}  twist v=({tw[0]:+.5f}, {tw[1]:+.5f}) m/s "
                f"ω={tw[2]:+.5f} rad/s  λ_n=({s['lambda_n'][0]:.4f}, {s['lambda_n'][1]:.4f}) N  "
                f"λ_t=({s['lambda_t'][0]:+.4f}, {s['lambda_t'][1]:+.4f}) N"
                + ("  (force family)" if s["indeterminate"] else "")
            )
        for j, c in enumerate(result["contacts"]):
            state = "" if c["active"] else " (inactive)"
            print(f"  contact {j + 1}: gap {c['gap_m'] * 1e3:.2f} mm on edge {c['edge']}{state}")
    if args.json:
        emit_json(result)
    return 0
