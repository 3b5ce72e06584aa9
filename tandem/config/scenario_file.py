"""Load a scenario TOML file into a validated `messages.scenario.Scenario`.

Every problem is reported as `FILE:LINE: FIELD: expected …, found …` (or `--set FIELD=…` for an override),
and every problem in the file is found, not only the first. Overrides (`--set key.path=value`) are applied to
the parsed file before validation, so they are checked exactly like the file.

A key left out takes its dataclass field's default (`messages.scenario`): no default is written here.
"""

from __future__ import annotations

import math
import re
import stat
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np

from drivers.registry import protocol_names
from geometry.polygon import centroid, contains_point
from messages.keys import DEFAULT_ROBOT_IDS, NOT_ROBOT_NAMES, PART_BODY, body_names, is_key_chunk
from messages.scenario import (
    BaseSpec,
    BoundsSpec,
    CalibrationSpec,
    ContactSpec,
    ControlSpec,
    ErrorSpec,
    FrictionSpec,
    HardwareSpec,
    HardwareTrackerSpec,
    MechanicsSpec,
    ObstacleSpec,
    PartSpec,
    PhiSpec,
    PlanningSpec,
    Point,
    PrimitiveSpec,
    RobotSpec,
    SamplingSpec,
    Scenario,
    SimCellSpec,
    SupportSpec,
    TaskSpec,
    TrackerSpec,
    TrackingSpec,
    WorkspaceSpec,
    field_default,
)
from sim_backend.mechanics.support_friction import support_loads
from tandem.config.rules import as_number, bounds, number_ok, polygon_problem, range_text, shortened
from tandem.config.shipped import resolve_scenario, shipped_scenario
from tandem.errors import InputError

SCHEMA_VERSION = 1
_NAME_RE = re.compile(r"^[A-Za-z0-9_+.][A-Za-z0-9_+.-]*$")


@dataclass(frozen=True)
class Problem:
    """One problem found in a scenario: where, which field, what was expected and found."""

    where: str
    field: str
    expected: str
    found: str

    def __str__(self) -> str:
        return f"{self.where}: {self.field}: expected {self.expected}, found {self.found}"


class ScenarioError(InputError):
    """A scenario file that cannot be used; `problems` lists every problem found."""

    def __init__(self, path: str, problems: Sequence[Problem]) -> None:
        self.path = path
        self.problems = tuple(problems)
        lines = "\n".join(f"  {p}" for p in self.problems)
        super().__init__(f"invalid scenario {path} ({len(self.problems)} problem(s)):\n{lines}")


class _Locator:
    """Line numbers of keys in a TOML text (tables, arrays of tables, keys; inline tables by their key)."""

    _HEADER = re.compile(r"^\s*(\[\[?)\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")
    _KEY = re.compile(r"^\s*(\"[^\"]*\"|'[^']*'|[A-Za-z0-9_.+-]+)\s*=")

    def __init__(self, text: str) -> None:
        self.lines: dict[str, int] = {}
        counters: dict[str, int] = {}
        table = ""
        for number, line in enumerate(text.splitlines(), start=1):
            header = self._HEADER.match(line)
            if header and not self._KEY.match(line):
                name = self._clean(header.group(2))
                if header.group(1) == "[[":
                    index = counters.get(name, -1) + 1
                    counters[name] = index
                    table = f"{name}[{index}]"
                else:
                    table = name
                self.lines.setdefault(table, number)
                continue
            key = self._KEY.match(line)
            if key:
                path = f"{table}.{self._clean(key.group(1))}" if table else self._clean(key.group(1))
                self.lines.setdefault(path, number)

    @staticmethod
    def _clean(name: str) -> str:
        return ".".join(part.strip().strip("\"'") for part in name.split("."))

    def line(self, path: str) -> int | None:
        """Line of `path` or of its nearest enclosing key; None when nothing encloses it."""
        probe = path
        while probe:
            if probe in self.lines:
                return self.lines[probe]
            cut = max(probe.rfind("."), probe.rfind("["))
            probe = probe[:cut] if cut > 0 else ""
        return None


@dataclass
class _Checker:
    """Collects problems while reading the raw dict."""

    path: str
    locator: _Locator
    overridden: set[str] = field(default_factory=set)
    problems: list[Problem] = field(default_factory=list)

    def where(self, fld: str) -> str:
        for o in self.overridden:
            if fld == o or fld.startswith((o + ".", o + "[")):
                return "--set"
        line = self.locator.line(fld)
        return f"{self.path}:{line}" if line else self.path

    def add(self, fld: str, expected: str, found: object) -> None:
        text = found if isinstance(found, str) and found.startswith("<") else repr(found)
        self.problems.append(Problem(self.where(fld), fld, expected, str(text)))


_MISSING = object()


def _is_number(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


class _Table:
    """Typed access to one TOML table; reports unknown keys when closed."""

    def __init__(self, chk: _Checker, data: object, prefix: str, required: bool = True) -> None:
        self.chk = chk
        self.prefix = prefix
        self.used: set[str] = set()
        self.present = isinstance(data, dict)
        if data is _MISSING or data is None:
            self.data: dict[str, Any] = {}
            if required:
                chk.add(prefix, "a table", "<missing>")
        elif not isinstance(data, dict):
            chk.add(prefix, "a table", data)
            self.data = {}
        else:
            self.data = data

    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def raw(self, name: str) -> object:
        self.used.add(name)
        return self.data.get(name, _MISSING)

    def number(
        self,
        name: str,
        *,
        default: float | None = None,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
        unit: str = "",
    ) -> float:
        value = self.raw(name)
        # No field is unbounded either way: a magnitude no lab cell has (a mass of 1e308 kg or 1e-300 kg, a 1e9 m
        # wall) is refused here, naming the field, rather than blamed on the mechanics later (rules.bounds).
        low, high, low_open = bounds(lo, hi, lo_open, unit)
        desc = range_text(low, high, unit, low_open)
        if value is _MISSING:
            if default is None:
                self.chk.add(self.key(name), desc, "<missing>")
                return math.nan
            return default
        x = as_number(value)
        if x is None:
            self.chk.add(self.key(name), desc, value)
            return math.nan
        if not number_ok(x, low, high, low_open):
            self.chk.add(self.key(name), desc, value)
        return x

    def angle(
        self, name: str, *, default_rad: float | None = None, lo: float | None = None, hi: float | None = None
    ) -> float:
        """A key given in degrees, returned in radians; a missing key is `default_rad` exactly (not converted twice).

        `lo` and `hi` are in degrees; the lower bound is open.
        """
        if default_rad is not None and self.raw(name) is _MISSING:
            return default_rad
        return math.radians(self.number(name, lo=lo, hi=hi, lo_open=lo is not None, unit="deg"))

    def integer(self, name: str, *, lo: int, hi: int) -> int:
        value = self.raw(name)
        desc = f"an integer in [{lo}, {hi}]"
        if value is _MISSING or isinstance(value, bool) or not isinstance(value, int):
            self.chk.add(self.key(name), desc, "<missing>" if value is _MISSING else value)
            return -1
        if not lo <= value <= hi:
            self.chk.add(self.key(name), desc, value)
            return -1
        return value

    def boolean(self, name: str, *, default: bool) -> bool:
        value = self.raw(name)
        if value is _MISSING:
            return default
        if not isinstance(value, bool):
            self.chk.add(self.key(name), "true or false", value)
            return default
        return value

    def string(self, name: str, *, default: str | None = None, choices: Sequence[str] | None = None) -> str:
        value = self.raw(name)
        desc = "one of " + ", ".join(repr(c) for c in choices) if choices else "a string"
        if value is _MISSING:
            if default is None:
                self.chk.add(self.key(name), desc, "<missing>")
                return ""
            return default
        if not isinstance(value, str) or (choices is not None and value not in choices):
            self.chk.add(self.key(name), desc, value)
            return default or ""
        return value

    def vector(self, name: str, n: int, *, default: Sequence[float] | None = None, unit: str = "") -> tuple[float, ...]:
        value = self.raw(name)
        desc = f"a list of {n} numbers{' [' + unit + ']' if unit else ''}"
        if value is _MISSING:
            if default is None:
                self.chk.add(self.key(name), desc, "<missing>")
                return (math.nan,) * n
            return tuple(default)
        if not isinstance(value, list) or len(value) != n or not all(_is_number(v) for v in value):
            self.chk.add(self.key(name), desc, value)
            return (math.nan,) * n
        return tuple(float(v) for v in value)

    def points(self, name: str, *, min_count: int, exact: int | None = None) -> tuple[Point, ...] | None:
        value = self.raw(name)
        count = f"exactly {exact}" if exact else f"at least {min_count}"
        desc = f"a list of {count} [x, y] points [m]"
        if value is _MISSING:
            self.chk.add(self.key(name), desc, "<missing>")
            return None
        items = value if isinstance(value, list) else []
        ok = isinstance(value, list) and all(
            isinstance(v, list) and len(v) == 2 and all(_is_number(c) for c in v) for v in items
        )
        if not ok or len(items) < min_count or (exact is not None and len(items) != exact):
            self.chk.add(self.key(name), desc, value)
            return None
        pts = tuple((float(v[0]), float(v[1])) for v in items)
        if not all(math.isfinite(c) for p in pts for c in p):
            self.chk.add(self.key(name), "finite coordinates", value)
            return None
        return pts

    def close(self) -> None:
        for name in self.data:
            if name not in self.used:
                allowed = ", ".join(sorted(self.used))
                self.chk.add(self.key(name), f"a known key ({allowed})", "<unknown key>")


def _interval(t: _Table, name: str, lo: float, hi: float) -> Point:
    a, b = t.vector(name, 2)
    if math.isfinite(a) and math.isfinite(b) and not lo <= a <= b <= hi:
        t.chk.add(t.key(name), f"[lo, hi] with {lo:g} ≤ lo ≤ hi ≤ {hi:g}", [a, b])
    return (a, b)


def _polygon(t: _Table, name: str) -> tuple[Point, ...] | None:
    """A simple, clockwise polygon."""
    pts = t.points(name, min_count=3)
    if pts is None:
        return None
    problem = polygon_problem(pts)
    if problem is not None:
        t.chk.add(t.key(name), *problem)
        return None
    return pts


def _read_part(chk: _Checker, raw: Mapping[str, object]) -> PartSpec | None:
    t = _Table(chk, raw.get("part", _MISSING), "part")
    verts = _polygon(t, "vertices_m")
    mass = t.number("mass_kg", lo=0.0, lo_open=True, unit="kg")
    given = "com_m" in t.data
    com_given = t.vector("com_m", 2, default=(math.nan, math.nan), unit="m")
    t.close()
    if verts is None:
        return None
    v = np.array(verts)
    if not given:
        c = centroid(v)
        return PartSpec(vertices_m=verts, mass_kg=mass, com_m=(float(c[0]), float(c[1])))
    com = (com_given[0], com_given[1])
    if all(math.isfinite(x) for x in com) and not contains_point(v, np.array(com)):
        chk.add("part.com_m", "a centre of mass strictly inside the part polygon", list(com))
    return PartSpec(vertices_m=verts, mass_kg=mass, com_m=com)


def _read_primitives(chk: _Checker, raw: Mapping[str, object], part: PartSpec | None) -> tuple[PrimitiveSpec, ...]:
    # A new part has no primitives until `tandem synthesize` makes them: none (absent or `primitives = []`) is
    # a valid scenario; what needs them says so when asked for one.
    items = raw.get("primitives", [])
    if not isinstance(items, list):
        chk.add("primitives", "an array of [[primitives]] tables", items)
        return ()
    n = len(part.vertices_m) if part else 0
    lengths = []
    if part:
        v = np.array(part.vertices_m)
        lengths = list(np.hypot(*(np.roll(v, -1, axis=0) - v).T))
    out: list[PrimitiveSpec] = []
    seen: dict[str, int] = {}
    for i, item in enumerate(items):
        prefix = f"primitives[{i}]"
        t = _Table(chk, item, prefix)
        name = t.string("name")
        if name and (not _NAME_RE.match(name) or not name.isascii()):
            chk.add(f"{prefix}.name", "an ASCII name of letters, digits, _ + . - not starting with '-'", name)
        if name in seen:
            chk.add(f"{prefix}.name", f"a unique name (primitives[{seen[name]}] is also called it)", name)
        seen.setdefault(name, i)
        kind = t.string("kind", choices=("translation", "rotation"))
        distance = t.number("distance_m", lo=0.0, lo_open=True, unit="m")
        robots = []
        for r in (1, 2):
            rt = _Table(chk, t.raw(f"robot{r}"), f"{prefix}.robot{r}")
            vert = rt.integer("vertex", lo=0, hi=max(n - 1, 0))
            s = rt.number("s_m", lo=0.0, unit="m")
            if 0 <= vert < len(lengths) and math.isfinite(s) and s > lengths[vert] + 1e-12:
                chk.add(
                    f"{prefix}.robot{r}.s_m",
                    f"an arc length within edge {vert} ([0, {lengths[vert]:.4g}] m)",
                    s,
                )
            # 0 is a robot that holds still at its contact while the other pushes (a pivot).
            speed = rt.number("v_m_s", lo=0.0, unit="m/s")
            phi = rt.number("phi_rad", lo=-math.pi / 2, hi=math.pi / 2, lo_open=True, unit="rad")
            if math.isfinite(phi) and abs(abs(phi) - math.pi / 2) < 1e-9:
                chk.add(f"{prefix}.robot{r}.phi_rad", "a heading that pushes into the edge (|φ| < π/2)", phi)
            rt.close()
            robots.append(ContactSpec(vertex=vert, s_m=s, v_m_s=speed, phi_rad=phi))
        t.close()
        if all(rb.v_m_s == 0.0 for rb in robots):
            chk.add(f"{prefix}.robot2.v_m_s", "a speed > 0 for at least one of the two robots", 0.0)
        if part and kind and all(0 <= rb.vertex < n and math.isfinite(rb.phi_rad) for rb in robots):
            _check_kind(chk, prefix, kind, part, robots)
        out.append(
            PrimitiveSpec(
                name=name,
                kind=cast(Any, kind),
                robots=(robots[0], robots[1]),
                distance_m=distance,
            )
        )
    return tuple(out)


def _check_kind(chk: _Checker, prefix: str, kind: str, part: PartSpec, robots: list[ContactSpec]) -> None:
    v = np.array(part.vertices_m)
    heads = []
    for rb in robots:
        d = v[(rb.vertex + 1) % len(v)] - v[rb.vertex]
        e = d / np.hypot(*d)
        n_in = np.array([e[1], -e[0]])
        c, s = math.cos(rb.phi_rad), math.sin(rb.phi_rad)
        heads.append(np.array([c * n_in[0] - s * n_in[1], s * n_in[0] + c * n_in[1]]))
    # Both robots on one line of motion at one speed translate the part; anything else turns it.
    same = float(np.hypot(*(heads[0] - heads[1]))) < 1e-6 and robots[0].v_m_s == robots[1].v_m_s
    if kind == "translation" and not same:
        chk.add(f"{prefix}.kind", "'rotation' (the two robots' headings or speeds differ)", kind)
    if kind == "rotation" and same:
        chk.add(f"{prefix}.kind", "'translation' (both robots move the same way at the same speed)", kind)


def _read_supports(chk: _Checker, raw: Mapping[str, object], part: PartSpec | None) -> SupportSpec:
    t = _Table(chk, raw.get("supports", _MISSING), "supports")
    pts = t.points("nominal_m", min_count=3, exact=3)
    min_bary = t.number("min_barycentric", default=field_default(SupportSpec, "min_barycentric"), lo=0.0, hi=1.0 / 3.0)
    vsets = t.boolean("include_vertex_sets", default=field_default(SupportSpec, "include_vertex_sets"))
    t.close()
    if pts is None:
        nan: Point = (math.nan, math.nan)
        return SupportSpec(nominal_m=(nan, nan, nan), min_barycentric=min_bary, include_vertex_sets=vsets)
    if part is not None:
        v = np.array(part.vertices_m)
        for k, pnt in enumerate(pts):
            inside = contains_point(v, np.array(pnt))
            on_edge = _on_boundary(v, np.array(pnt))
            if not (inside or on_edge):
                chk.add(f"supports.nominal_m[{k}]", "a support point on the part", list(pnt))
        rel = np.array(pts) - np.array(part.com_m)
        w = support_loads(rel, 1.0)
        if not np.all(np.isfinite(w)):
            chk.add("supports.nominal_m", "three non-collinear support points", [list(p) for p in pts])
        elif np.min(w) < min_bary:
            chk.add(
                "supports.nominal_m",
                f"a support triangle holding the COM with barycentric weights ≥ {min_bary:g}",
                f"<weights {np.round(w, 4).tolist()}>",
            )
    return SupportSpec(nominal_m=(pts[0], pts[1], pts[2]), min_barycentric=min_bary, include_vertex_sets=vsets)


def _on_boundary(v: np.ndarray[Any, Any], p: np.ndarray[Any, Any]) -> bool:
    for k in range(len(v)):
        a, b = v[k], v[(k + 1) % len(v)]
        d = b - a
        t = float(np.clip(np.dot(p - a, d) / np.dot(d, d), 0.0, 1.0))
        if np.hypot(*(a + t * d - p)) < 1e-9:
            return True
    return False


def _read_base(chk: _Checker, raw: Mapping[str, object]) -> BaseSpec:
    d = BaseSpec()
    t = _Table(chk, raw.get("base", _MISSING), "base", required=False)
    base = BaseSpec(
        wheel_base_m=t.number("wheel_base_m", default=d.wheel_base_m, lo=0.0, lo_open=True, unit="m"),
        wheel_speed_max_m_s=t.number(
            "wheel_speed_max_m_s", default=d.wheel_speed_max_m_s, lo=0.0, lo_open=True, unit="m/s"
        ),
        wheel_accel_max_m_s2=t.number(
            "wheel_accel_max_m_s2", default=d.wheel_accel_max_m_s2, lo=0.0, lo_open=True, unit="m/s²"
        ),
        push_force_max_N=t.number("push_force_max_N", default=d.push_force_max_N, lo=0.0, lo_open=True, unit="N"),
    )
    t.close()
    return base


def _read_tracker(chk: _Checker, raw: Mapping[str, object]) -> TrackerSpec:
    d = TrackerSpec()
    t = _Table(chk, raw.get("tracker", _MISSING), "tracker", required=False)
    tracker = TrackerSpec(
        rate_hz=t.number("rate_hz", default=d.rate_hz, lo=0.0, lo_open=True, hi=10_000.0, unit="Hz"),
        bias_fraction=t.number("bias_fraction", default=d.bias_fraction, lo=0.0, hi=1.0),
        latency_s=t.number("latency_s", default=d.latency_s, lo=0.0, hi=10.0, unit="s"),
        dropout_probability=t.number("dropout_probability", default=d.dropout_probability, lo=0.0, hi=0.99),
    )
    t.close()
    return tracker


def _read_sim_cell(chk: _Checker, raw: Mapping[str, object]) -> SimCellSpec:
    """`[sim_cell]`: the real cell's errors the simulated backend gives its bases and tracker (all 0 by default)."""
    d = SimCellSpec()
    t = _Table(chk, raw.get("sim_cell", _MISSING), "sim_cell", required=False)

    spec = SimCellSpec(
        wheel_scale_max=t.number("wheel_scale_max", default=d.wheel_scale_max, lo=0.0, hi=0.5),
        wheel_base_error_max=t.number("wheel_base_error_max", default=d.wheel_base_error_max, lo=0.0, hi=0.5),
        marker_offset_max_m=t.number("marker_offset_max_m", default=d.marker_offset_max_m, lo=0.0, hi=1.0, unit="m"),
        marker_heading_max_rad=math.radians(
            t.number(
                "marker_heading_max_deg", default=math.degrees(d.marker_heading_max_rad), lo=0.0, hi=45.0, unit="deg"
            )
        ),
        part_marker_offset_max_m=t.number(
            "part_marker_offset_max_m", default=d.part_marker_offset_max_m, lo=0.0, hi=1.0, unit="m"
        ),
        part_marker_heading_max_rad=math.radians(
            t.number(
                "part_marker_heading_max_deg",
                default=math.degrees(d.part_marker_heading_max_rad),
                lo=0.0,
                hi=45.0,
                unit="deg",
            )
        ),
        latency_max_s=t.number("latency_max_s", default=d.latency_max_s, lo=0.0, hi=1.0, unit="s"),
        jitter_s=t.number("jitter_s", default=d.jitter_s, lo=0.0, hi=1.0, unit="s"),
        clock_offset_max_s=t.number("clock_offset_max_s", default=d.clock_offset_max_s, lo=0.0, hi=60.0, unit="s"),
    )
    t.close()
    return spec


def _read_calibration(chk: _Checker, raw: Mapping[str, object], bodies: tuple[str, ...]) -> tuple[CalibrationSpec, ...]:
    """`[calibration.<body>]`: what `tandem calibrate` measured, per robot (and the part's marker)."""
    table = raw.get("calibration", _MISSING)
    if table is _MISSING:
        return ()
    if not isinstance(table, dict):
        chk.add("calibration", "a table of [calibration.<body>] tables", table)
        return ()
    out = []
    for body, data in table.items():
        prefix = f"calibration.{body}"
        if body not in bodies:
            chk.add(prefix, "a body of the scenario (" + ", ".join(bodies) + ")", body)
            continue
        t = _Table(chk, data, prefix)
        d = CalibrationSpec(body)
        marker = (
            t.number("marker_x_m", default=d.marker[0], lo=-1.0, hi=1.0, unit="m"),
            t.number("marker_y_m", default=d.marker[1], lo=-1.0, hi=1.0, unit="m"),
            math.radians(
                t.number("marker_theta_deg", default=math.degrees(d.marker[2]), lo=-45.0, hi=45.0, unit="deg")
            ),
        )
        if body != PART_BODY:
            base = t.raw("wheel_base_m")
            spec = CalibrationSpec(
                body,
                left_scale=t.number("left_scale", default=d.left_scale, lo=0.5, hi=1.5),
                right_scale=t.number("right_scale", default=d.right_scale, lo=0.5, hi=1.5),
                wheel_base_m=None if base is _MISSING else t.number("wheel_base_m", lo=0.0, lo_open=True, unit="m"),
                marker=marker,
                latency_s=t.number("latency_s", default=d.latency_s, lo=0.0, hi=1.0, unit="s"),
                residual_m=t.number("residual_m", default=d.residual_m, lo=0.0, hi=1.0, unit="m"),
                residual_rad=math.radians(
                    t.number("residual_deg", default=math.degrees(d.residual_rad), lo=0.0, hi=45.0, unit="deg")
                ),
                scale_sigma=t.number("scale_sigma", default=d.scale_sigma, lo=0.0, hi=0.5),
            )
        else:
            spec = CalibrationSpec(body, marker=marker)
        t.close()
        out.append(spec)
    return tuple(out)


def _robot_ids(t: _Table) -> tuple[str, str]:
    """`[robot] ids`: the team's two robot names (keys, identities and tracker bodies), "r1", "r2" by default."""
    value = t.raw("ids")
    if value is _MISSING:
        return DEFAULT_ROBOT_IDS
    expected = (
        "two different names of letters, digits, '_' or '-' (not " + ", ".join(repr(n) for n in NOT_ROBOT_NAMES) + ")"
    )
    names = [v for v in value if isinstance(v, str)] if isinstance(value, list) else []
    ok = isinstance(value, list) and len(names) == len(value) == 2 and names[0] != names[1]
    if not ok or not all(is_key_chunk(n) and n not in NOT_ROBOT_NAMES for n in names):
        t.chk.add(t.key("ids"), expected, value)
        return DEFAULT_ROBOT_IDS
    return (names[0], names[1])


def _read_control(chk: _Checker, raw: Mapping[str, object], robot: RobotSpec) -> ControlSpec:
    d = ControlSpec()
    t = _Table(chk, raw.get("control", _MISSING), "control", required=False)

    def positive(name: str, unit: str) -> float:
        return t.number(name, default=getattr(d, name), lo=0.0, lo_open=True, unit=unit)

    def non_negative(name: str, unit: str) -> float:
        return t.number(name, default=getattr(d, name), lo=0.0, unit=unit)

    control = ControlSpec(
        rate_hz=t.number("rate_hz", default=d.rate_hz, lo=0.1, hi=1000.0, unit="Hz"),
        gain_per_s=positive("gain_per_s", "1/s"),
        offset_m=positive("offset_m", "m"),
        accel_m_s2=positive("accel_m_s2", "m/s²"),
        approach_gap_m=non_negative("approach_gap_m", "m"),
        retreat_m=non_negative("retreat_m", "m"),
        clearance_margin_m=non_negative("clearance_margin_m", "m"),
        obstacle_margin_m=non_negative("obstacle_margin_m", "m"),
        transit_speed_m_s=positive("transit_speed_m_s", "m/s"),
        transit_accel_m_s2=positive("transit_accel_m_s2", "m/s²"),
        turn_rate_rad_s=positive("turn_rate_rad_s", "rad/s"),
        lead_in_m=non_negative("lead_in_m", "m"),
        start_slack_s=non_negative("start_slack_s", "s"),
        sense_window_s=positive("sense_window_s", "s"),
        stale_after_s=positive("stale_after_s", "s"),
        max_body_speed_m_s=positive("max_body_speed_m_s", "m/s"),
        max_body_spin_rad_s=positive("max_body_spin_rad_s", "rad/s"),
    )
    if math.isfinite(robot.radius_m) and control.offset_m > robot.radius_m:
        chk.add("control.offset_m", f"an offset ≤ the robot radius ({robot.radius_m:g} m)", control.offset_m)
    t.close()
    return control


def _read_planning(chk: _Checker, raw: Mapping[str, object]) -> PlanningSpec:
    d = PlanningSpec()
    t = _Table(chk, raw.get("planning", _MISSING), "planning", required=False)
    spec = PlanningSpec(
        planner=t.string("planner", default=d.planner, choices=("rrtconnect", "prm")),
        time_limit_s=t.number("time_limit_s", default=d.time_limit_s, lo=0.0, lo_open=True, hi=3600.0, unit="s"),
        margin_m=t.number("margin_m", default=d.margin_m, lo=0.0, unit="m"),
        check_step_m=t.number("check_step_m", default=d.check_step_m, lo=1e-4, hi=0.5, unit="m"),
        attempts=d.attempts if "attempts" not in t.data else t.integer("attempts", lo=1, hi=1000),
        correction_room=t.boolean("correction_room", default=d.correction_room),
    )
    t.close()
    return spec


def _read_tracking(chk: _Checker, raw: Mapping[str, object]) -> TrackingSpec:
    d = TrackingSpec()
    t = _Table(chk, raw.get("tracking", _MISSING), "tracking", required=False)
    heading = t.angle("heading_tolerance_deg", default_rad=d.heading_tolerance_rad, lo=0.0, hi=90.0)
    limit = t.raw("max_primitives")
    max_prims = d.max_primitives
    if limit is not _MISSING:
        t.used.discard("max_primitives")
        max_prims = t.integer("max_primitives", lo=1, hi=100_000)
    spec = TrackingSpec(
        heading_tolerance_rad=heading,
        lateral_tolerance_m=t.number("lateral_tolerance_m", default=d.lateral_tolerance_m, lo=0.0, unit="m"),
        min_push_m=t.number("min_push_m", default=d.min_push_m, lo=1e-3, unit="m"),
        push_step_m=t.number("push_step_m", default=d.push_step_m, lo=1e-3, unit="m"),
        stop_fraction=t.number("stop_fraction", default=d.stop_fraction, lo=0.0, lo_open=True, hi=1.0),
        max_primitives=max_prims,
        goal_corrections=(
            d.goal_corrections if "goal_corrections" not in t.data else t.integer("goal_corrections", lo=0, hi=100_000)
        ),
        heading_bias_pushes=(
            d.heading_bias_pushes
            if "heading_bias_pushes" not in t.data
            else t.integer("heading_bias_pushes", lo=0, hi=100_000)
        ),
        envelope_samples=(
            d.envelope_samples if "envelope_samples" not in t.data else t.integer("envelope_samples", lo=10, hi=100_000)
        ),
    )
    t.close()
    return spec


def _read_workspace(chk: _Checker, raw: Mapping[str, object]) -> WorkspaceSpec | None:
    data = raw.get("workspace", _MISSING)
    if data is _MISSING:
        return None
    t = _Table(chk, data, "workspace")
    b = t.vector("bounds_m", 4, unit="m")
    if all(math.isfinite(x) for x in b) and not (b[0] < b[2] and b[1] < b[3]):
        chk.add("workspace.bounds_m", "[xmin, ymin, xmax, ymax] with xmin < xmax and ymin < ymax", list(b))
    obstacles = []
    items = t.raw("obstacles")
    if items is not _MISSING:
        if not isinstance(items, list):
            chk.add("workspace.obstacles", "an array of [[workspace.obstacles]] tables", items)
            items = []
        for i, item in enumerate(items):
            ot = _Table(chk, item, f"workspace.obstacles[{i}]")
            name = ot.string("name", default=f"obstacle{i}")
            pts = ot.points("vertices_m", min_count=3)
            ot.close()
            problem = None if pts is None else polygon_problem(pts, clockwise=False)
            if problem is not None:
                chk.add(f"workspace.obstacles[{i}].vertices_m", *problem)
            elif pts is not None:
                obstacles.append(ObstacleSpec(name=name, vertices_m=pts))
    t.close()
    return WorkspaceSpec(bounds_m=(b[0], b[1], b[2], b[3]), obstacles=tuple(obstacles))


def _read_task(chk: _Checker, raw: Mapping[str, object]) -> TaskSpec | None:
    data = raw.get("task", _MISSING)
    if data is _MISSING:
        return None
    t = _Table(chk, data, "task")

    def pose(name: str) -> tuple[float, float, float]:
        pt = _Table(chk, t.raw(name), t.key(name))
        x = pt.number("x_m", unit="m")
        y = pt.number("y_m", unit="m")
        th = pt.number("theta_deg", unit="deg")
        pt.close()
        return (x, y, math.radians(th))

    start = pose("start")
    goal = pose("goal")
    e_p = t.number("E_p_m", lo=0.0, lo_open=True, unit="m")
    tol = t.number(
        "goal_tolerance_m", default=field_default(TaskSpec, "goal_tolerance_m"), lo=0.0, lo_open=True, unit="m"
    )
    tol_rad = t.angle("goal_tolerance_deg", default_rad=field_default(TaskSpec, "goal_tolerance_rad"), lo=0.0)
    heading: float | None = field_default(TaskSpec, "approach_heading_rad")
    length: float = field_default(TaskSpec, "approach_length_m")
    if "approach" in t.data:
        at = _Table(chk, t.raw("approach"), "task.approach")
        h_deg = at.number("heading_deg", unit="deg")
        length = at.number("length_m", lo=0.0, lo_open=True, unit="m")
        at.close()
        heading = math.radians(h_deg)
        # The final push is a translation: one of the part's body axes must point along it at the goal.
        off = math.remainder(heading - goal[2], 0.5 * math.pi)
        if math.isfinite(off) and abs(off) > 1e-9:
            chk.add(
                "task.approach.heading_deg",
                "a heading along one of the part's body axes at the goal (goal θ + k·90°)",
                h_deg,
            )
    t.close()
    return TaskSpec(
        start=start,
        goal=goal,
        E_p_m=e_p,
        goal_tolerance_m=tol,
        goal_tolerance_rad=tol_rad,
        approach_heading_rad=heading,
        approach_length_m=length,
    )


def _string_map(t: _Table, name: str, keys: Sequence[str] | None) -> tuple[tuple[str, str], ...]:
    value = t.raw(name)
    if value is _MISSING:
        return ()
    desc = "a table of strings" + (f" with keys among {', '.join(keys)}" if keys else "")
    ok = isinstance(value, dict) and all(isinstance(v, str) and v for v in value.values())
    if not ok or (keys is not None and not set(cast(dict[str, Any], value)) <= set(keys)):
        t.chk.add(t.key(name), desc, value)
        return ()
    return tuple(sorted((str(k), str(v)) for k, v in cast(dict[str, Any], value).items()))


def _read_hardware(chk: _Checker, raw: Mapping[str, object], robot_ids: tuple[str, str]) -> HardwareSpec | None:
    if raw.get("hardware", _MISSING) is _MISSING:
        return None
    d = HardwareSpec()
    t = _Table(chk, raw.get("hardware"), "hardware")
    listen = t.raw("listen")
    if listen is _MISSING:
        endpoints = d.listen
    elif isinstance(listen, list) and listen and all(isinstance(e, str) for e in listen):
        endpoints = tuple(listen)
    else:
        chk.add(t.key("listen"), 'a non-empty list of Zenoh endpoints like "tcp/0.0.0.0:7447"', listen)
        endpoints = d.listen
    cell = t.string("cell", default=d.cell)
    if not is_key_chunk(cell):
        chk.add(t.key("cell"), "one key chunk of letters, digits, '_' or '-'", cell)
    tracker = None
    tr_raw = t.raw("tracker")
    if tr_raw is not _MISSING:
        tt = _Table(chk, tr_raw, t.key("tracker"))
        tracker = HardwareTrackerSpec(
            system=tt.string("system"),
            host=tt.string("host", default=field_default(HardwareTrackerSpec, "host")),
            bodies=_string_map(tt, "bodies", body_names(robot_ids)),
            options=_string_map(tt, "options", None),
        )
        if not tracker.bodies:
            chk.add(tt.key("bodies"), 'a table of cell body = tracker body, e.g. { part = "lshape" }', "<missing>")
        tt.close()
    spec = HardwareSpec(
        cell=cell,
        protocol=t.string("protocol", default=d.protocol, choices=protocol_names()),
        ports=_string_map(t, "ports", robot_ids),
        listen=endpoints,
        tracker=tracker,
        realtime=t.integer("realtime", lo=0, hi=99) if t.raw("realtime") is not _MISSING else d.realtime,
    )
    t.close()
    return spec


def parse_scenario(raw: Mapping[str, object], chk: _Checker) -> Scenario | None:
    """Build a `Scenario` from a parsed TOML dict, collecting problems in `chk`."""
    top = _Table(chk, dict(raw), "")
    version = top.raw("schema_version")
    if version != SCHEMA_VERSION:
        chk.add("schema_version", f"{SCHEMA_VERSION}", "<missing>" if version is _MISSING else version)
    name = top.string("name")
    if name and not _NAME_RE.match(name):
        # The name goes into file names (the default run log): no path separators, nothing outside ASCII.
        chk.add("name", "an ASCII name of letters, digits, _ + . - not starting with '-'", name)
    description = top.string("description", default=field_default(Scenario, "description"))
    for section in (
        "part",
        "robot",
        "friction",
        "errors",
        "supports",
        "phi",
        "sampling",
        "mechanics",
        "bounds",
        "primitives",
        "base",
        "tracker",
        "sim_cell",
        "calibration",
        "control",
        "planning",
        "tracking",
        "workspace",
        "task",
        "hardware",
    ):
        top.raw(section)
    top.close()

    part = _read_part(chk, raw)
    rt = _Table(chk, raw.get("robot", _MISSING), "robot")
    robot = RobotSpec(
        radius_m=rt.number("radius_m", lo=0.0, lo_open=True, unit="m"),
        mass_kg=rt.number("mass_kg", lo=0.0, lo_open=True, unit="kg"),
        ids=_robot_ids(rt),
    )
    rt.close()

    ft = _Table(chk, raw.get("friction", _MISSING), "friction")
    mu_s = _interval(ft, "mu_s_range", 0.0, 10.0)
    mu_s_nom = ft.number("mu_s_nominal", lo=0.0, lo_open=True)
    mu_c = _interval(ft, "mu_c_range", 0.0, 10.0)
    mu_c_nom = ft.number("mu_c_nominal", lo=0.0)
    for key, rng, nom in (("mu_s_nominal", mu_s, mu_s_nom), ("mu_c_nominal", mu_c, mu_c_nom)):
        if all(math.isfinite(x) for x in (*rng, nom)) and not rng[0] <= nom <= rng[1]:
            chk.add(f"friction.{key}", f"a value inside its range [{rng[0]:g}, {rng[1]:g}]", nom)
    if mu_s[0] == 0.0:
        chk.add(
            "friction.mu_s_range",
            "a lower bound > 0 (the quasi-static model needs floor friction)",
            list(mu_s),
        )
    ft.close()
    friction = FrictionSpec(mu_s_range=mu_s, mu_s_nominal=mu_s_nom, mu_c_range=mu_c, mu_c_nominal=mu_c_nom)

    et = _Table(chk, raw.get("errors", _MISSING), "errors")
    errors = ErrorSpec(
        E_t_m=et.number("E_t_m", lo=0.0, unit="m"),
        E_theta_rad=math.radians(et.number("E_theta_deg", lo=0.0, hi=45.0, unit="deg")),
        E_d_m=et.number("E_d_m", lo=0.0, unit="m"),
        E_v_m_s=et.number("E_v_m_s", lo=0.0, unit="m/s"),
    )
    et.close()

    md = MechanicsSpec()
    mt = _Table(chk, raw.get("mechanics", _MISSING), "mechanics", required=False)
    mechanics = MechanicsSpec(
        # Below 0.1 ms a primitive takes hundreds of thousands of steps: degenerate, not finer.
        dt_s=mt.number("dt_s", default=md.dt_s, lo=1e-4, hi=1.0, unit="s"),
        g_m_s2=mt.number("g_m_s2", default=md.g_m_s2, lo=0.0, lo_open=True, unit="m/s²"),
        contact_gap_m=mt.number("contact_gap_m", default=md.contact_gap_m, lo=0.0, unit="m"),
        smoothing=mt.number("smoothing", default=md.smoothing, lo=0.0, lo_open=True, hi=1e-2),
        implementation=cast(
            Literal["compiled", "reference"],
            mt.string("implementation", default=md.implementation, choices=("compiled", "reference")),
        ),
    )
    mt.close()

    supports = _read_supports(chk, raw, part)

    pt = _Table(chk, raw.get("phi", _MISSING), "phi")
    phi = PhiSpec(
        lambda_min_N=pt.number("lambda_min_N", lo=0.0, unit="N"),
        t_max_N=pt.number("t_max_N", lo=0.0, lo_open=True, unit="N"),
        eq8_form=cast(
            Any, pt.string("eq8_form", default=field_default(PhiSpec, "eq8_form"), choices=("printed", "energy"))
        ),
        eq8_factor=pt.number("eq8_factor", default=field_default(PhiSpec, "eq8_factor"), lo=0.0, lo_open=True),
        vertex_clearance_m=pt.number("vertex_clearance_m", lo=0.0, unit="m"),
    )
    pt.close()

    sd = SamplingSpec()
    st = _Table(chk, raw.get("sampling", _MISSING), "sampling", required=False)
    sampling = SamplingSpec(
        boundary_fraction=st.number("boundary_fraction", default=sd.boundary_fraction, lo=0.0, hi=1.0),
        dwell_mean_s=st.number("dwell_mean_s", default=sd.dwell_mean_s, lo=0.0, lo_open=True, unit="s"),
    )
    st.close()

    bt = _Table(chk, raw.get("bounds", _MISSING), "bounds", required=False)
    bounds = BoundsSpec(
        form=cast(Any, bt.string("form", default=field_default(BoundsSpec, "form"), choices=("printed", "corrected"))),
        # Δd has no dataclass default: left out, it is this scenario's own E_d.
        ratchet_m=bt.number("ratchet_m", default=errors.E_d_m, lo=0.0, unit="m"),
        overshoot_m=bt.number("overshoot_m", default=field_default(BoundsSpec, "overshoot_m"), lo=0.0, unit="m"),
    )
    bt.close()

    primitives = _read_primitives(chk, raw, part)
    base = _read_base(chk, raw)
    tracker = _read_tracker(chk, raw)
    sim_cell = _read_sim_cell(chk, raw)
    calibration = _read_calibration(chk, raw, body_names(robot.ids))
    control = _read_control(chk, raw, robot)
    planning = _read_planning(chk, raw)
    tracking = _read_tracking(chk, raw)
    workspace = _read_workspace(chk, raw)
    task = _read_task(chk, raw)
    hardware = _read_hardware(chk, raw, robot.ids)
    if chk.problems or part is None:
        return None
    return Scenario(
        name=name,
        description=description,
        part=part,
        robot=robot,
        friction=friction,
        errors=errors,
        supports=supports,
        phi=phi,
        sampling=sampling,
        mechanics=mechanics,
        bounds=bounds,
        primitives=primitives,
        base=base,
        tracker=tracker,
        sim_cell=sim_cell,
        calibration=calibration,
        control=control,
        planning=planning,
        tracking=tracking,
        workspace=workspace,
        task=task,
        hardware=hardware,
        source=chk.path,
    )


def parse_override(text: str) -> tuple[str, object]:
    """Split `key.path=value` at the first '='; the value is read as a TOML value, else as a string.

    Raises:
        ValueError: no '=' or an empty key.
    """
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        msg = f"override {text!r}: expected KEY.PATH=VALUE (e.g. phi.t_max_N=6)"
        raise ValueError(msg)
    try:
        parsed: object = tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value
    except RecursionError as err:
        msg = f"override {key.strip()}: the value nests arrays or tables too deeply"
        raise ValueError(msg) from err
    return key.strip(), parsed


_PATH_RE = re.compile(r"([^.\[\]]+)|\[(\d+)\]")


def _apply_override(raw: dict[str, Any], key: str, value: object) -> str | None:
    """Set `key` (dotted, with [i] for array items) in `raw`; returns an error text or None."""
    parts: list[str | int] = [m.group(1) if m.group(1) is not None else int(m.group(2)) for m in _PATH_RE.finditer(key)]
    node: Any = raw
    for depth, part in enumerate(parts):
        last = depth == len(parts) - 1
        if isinstance(part, int):
            if not isinstance(node, list) or not 0 <= part < len(node):
                return f"{key}: no item [{part}] there"
            if last:
                node[part] = value
            else:
                node = node[part]
            continue
        if not isinstance(node, dict):
            return f"{key}: {part!r} is not inside a table"
        if last:
            node[part] = value
        else:
            node = node.setdefault(part, {})
    return None


MAX_SCENARIO_BYTES = 1 << 20
"""A scenario file is a page of TOML: anything larger is refused before it is read."""


def _read_toml(p: Path) -> tuple[dict[str, Any], str]:
    where = str(p)

    def refuse(found: str) -> ScenarioError:
        return ScenarioError(where, [Problem(where, "<file>", "a readable TOML file", f"<{found}>")])

    try:
        # A FIFO or a device would block the read or never end: only a regular file is opened.
        info = p.stat()
        if not stat.S_ISREG(info.st_mode):
            raise refuse("not a regular file")
        if info.st_size > MAX_SCENARIO_BYTES:
            raise refuse(f"{info.st_size} bytes, more than {MAX_SCENARIO_BYTES}")
        text = p.read_text(encoding="utf-8")
    except OSError as err:
        raise refuse(err.strerror or type(err).__name__) from err
    except UnicodeDecodeError as err:
        raise refuse(f"not UTF-8 text (byte {err.start})") from err
    try:
        return tomllib.loads(text), text
    except RecursionError as err:
        # tomllib parses nested arrays and inline tables recursively: thousands of levels exhaust the stack.
        raise ScenarioError(
            where, [Problem(where, "<syntax>", "valid TOML", "<arrays or tables nested too deeply>")]
        ) from err
    except tomllib.TOMLDecodeError as err:
        # Python 3.14 has err.lineno; earlier versions only say "(at line N, column M)".
        found_line = re.search(r"at line (\d+)", str(err))
        line = getattr(err, "lineno", None) or (int(found_line.group(1)) if found_line else None)
        raise ScenarioError(
            where, [Problem(f"{where}:{line}" if line else where, "<syntax>", "valid TOML", f"<{err}>")]
        ) from err


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """`over` on top of `base`: tables merge key by key, anything else (arrays included) is replaced."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _base_of(p: Path, parent: object, seen: tuple[Path, ...]) -> Path:
    """The file `extends = parent` in `p` names (relative to `p`, else a shipped name), checked for cycles."""
    where = str(p)
    if not isinstance(parent, str):
        raise ScenarioError(where, [Problem(where, "extends", "a file name (string)", repr(parent))])
    base_path = (p.parent / parent).resolve()
    if not base_path.exists() or base_path in seen:
        # A copied lab file says `extends = "assembly.toml"` far from the shipped files, or a local assembly.toml
        # extends "assembly.toml": the shipped one of that name (a file that exists, and is not the extending
        # file itself, always wins).
        base_path = (shipped_scenario(parent) or base_path).resolve()
    if base_path in seen:
        chain = " → ".join(str(x) for x in (*seen, base_path))
        raise ScenarioError(where, [Problem(where, "extends", "a chain without cycles", f"<{chain}>")])
    return base_path


def _resolve_extends(p: Path, raw: dict[str, Any], seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    """Merge the chain of `extends = "FILE"` (relative to the extending file, else a shipped name) under `raw`."""
    parent = raw.pop("extends", None)
    if parent is None:
        return raw
    base_path = _base_of(p, parent, seen)
    base_raw, _ = _read_toml(base_path)
    return _merge(_resolve_extends(base_path, base_raw, (*seen, base_path)), raw)


def extends_chain(path: str | Path) -> list[Path]:
    """`path` and every file its `extends` chain reads, in order (a file that will not parse ends the chain:
    loading it reports why).

    Raises:
        ScenarioError: an `extends` that is not a file name, or a cycle.
    """
    chain = [Path(path).resolve()]
    while True:
        try:
            raw, _ = _read_toml(chain[-1])
        except ScenarioError:
            return chain
        parent = raw.get("extends")
        if parent is None:
            return chain
        chain.append(_base_of(chain[-1], parent, tuple(chain)))


def load_scenario(path: str | Path, overrides: Sequence[str] = ()) -> Scenario:
    """Read, override and validate a scenario file.

    A file may start from another with `extends = "OTHER.toml"` (relative to it; when no such file exists, the
    shipped scenario of that name, e.g. `extends = "assembly"`): its tables are merged key by key over the
    other's, arrays and values replace.

    Args:
        path: the TOML file, or the name of a shipped scenario (`assembly`).
        overrides: `key.path=value` strings applied before validation.

    Raises:
        ScenarioError: the file is missing, not TOML, or has problems (all of them are listed).
    """
    p = resolve_scenario(path)
    where = str(path)
    raw, text = _read_toml(p)
    raw = _resolve_extends(p.resolve(), raw, (p.resolve(),))
    chk = _Checker(path=where, locator=_Locator(text))
    for item in overrides:
        try:
            key, value = parse_override(item)
        except ValueError as err:
            chk.problems.append(Problem("--set", shortened(item), "KEY.PATH=VALUE", f"<{err}>"))
            continue
        error = _apply_override(raw, key, value)
        if error:
            chk.problems.append(Problem("--set", key, "a key path into the scenario", f"<{error}>"))
        chk.overridden.add(key)
    scenario = parse_scenario(raw, chk)
    if chk.problems or scenario is None:
        raise ScenarioError(where, chk.problems or [Problem(where, "<file>", "a scenario", "<nothing usable>")])
    return scenario
