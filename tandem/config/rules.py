"""The one set of rules for outside input: what a number, a polygon or a count may be, for every reader.

The scenario loader (TOML), the contact reader (JSON) and the command line's counts all check with these, so
a value is refused or accepted the same way whichever door it comes in by, with the same words. Every
magnitude has a lower and an upper bound: far beyond any lab cell on either side (a 1 t part, a 1 g part),
and short of where the arithmetic stops meaning anything (a mass of 1e-300 kg divides to infinities).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from geometry.linalg import F64
from geometry.polygon import self_intersection, signed_area

MAX_POLYGON_VERTICES = 256
"""The most vertices a part or obstacle polygon may have: far more than a pushed part needs, few enough to check
quickly."""

LARGEST: dict[str, float] = {
    "m": 1000.0,
    "kg": 1000.0,
    "m/s": 10.0,
    "m/s²": 100.0,
    "N": 10_000.0,
    "s": 86_400.0,
    "Hz": 10_000.0,
    "1/s": 1000.0,
    "rad/s": 100.0,
    "rad": 100.0,
    "deg": 3600.0,
    "": 1e6,
}
"""The largest magnitude a value of each unit may have unless its own range says less: a 1 km workspace, a 1 t
part, 10 m/s."""

SMALLEST_POSITIVE: dict[str, float] = {
    "m": 1e-5,
    "kg": 1e-3,
    "m/s": 1e-6,
    "m/s²": 1e-4,
    "N": 1e-6,
    "s": 1e-4,
    "Hz": 1e-3,
    "1/s": 1e-6,
    "rad/s": 1e-6,
    "rad": 1e-6,
    "deg": 1e-4,
    "": 1e-9,
}
"""The smallest a value that must be positive may be, per unit: 10 µm, 1 g, 0.1 ms (the simulator's shortest
step). Below these a positive value is a typo or an attack, not a cell."""

MAX_SAMPLES = 1_000_000
"""The most Monte Carlo samples, trials or runs one command may ask for (a million samples of one primitive is
hours of work; more is a mistake, refused before anything runs)."""


def largest(unit: str) -> float:
    """The upper bound of a magnitude in `unit` (the dimensionless bound for a unit without one)."""
    return LARGEST.get(unit, LARGEST[""])


def smallest_positive(unit: str) -> float:
    """The lower bound of a magnitude in `unit` that must be > 0."""
    return SMALLEST_POSITIVE.get(unit, SMALLEST_POSITIVE[""])


def bounds(lo: float | None, hi: float | None, lo_open: bool, unit: str) -> tuple[float, float, bool]:
    """The interval a number must lie in, `(low, high, low_open)`: a field's own range, tightened by the unit's.

    "> 0" (an open lower bound at 0) becomes "≥ the unit's smallest positive value"; missing bounds become the
    unit's largest magnitude either side. The upper bound is always closed.
    """
    cap = largest(unit)
    high = cap if hi is None else min(hi, cap)
    if lo is None:
        return -cap, high, False
    if lo_open and lo == 0.0:
        return smallest_positive(unit), high, False
    return lo, high, lo_open


def range_text(low: float, high: float, unit: str, low_open: bool = False) -> str:
    """`a number in [lo, hi] [unit]`: what a reader says it expected."""
    u = f" [{unit}]" if unit else ""
    return f"a number in {'(' if low_open else '['}{low:g}, {high:g}]{u}"


def as_number(value: object) -> float | None:
    """`value` as a float when it is a real number (not a bool, not a string), else None; huge integers → inf."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    try:
        return float(value)
    except OverflowError:  # an integer beyond any float (TOML and JSON integers have no size limit)
        return math.inf


def number_ok(x: float, low: float, high: float, low_open: bool = False) -> bool:
    """`x` is finite and inside the interval (`bounds`)."""
    return math.isfinite(x) and (low < x if low_open else low <= x) and x <= high


def polygon_problem(vertices: Sequence[Sequence[float]] | F64, *, clockwise: bool = True) -> tuple[str, str] | None:
    """What is wrong with a part or obstacle polygon, as (expected, found), or None when it is usable.

    Usable: 3 to `MAX_POLYGON_VERTICES` vertices, simple (no repeated vertex, no two edges crossing), with an
    area. A part is listed clockwise (`clockwise`; interior on the right): Table I numbers its vertices that way
    and readers report edges in the input's own order, so a part is refused, never silently reversed. An
    obstacle's vertices are numbered by nothing, so it may go either way (`clockwise=False`).
    """
    n = len(vertices)
    if n > MAX_POLYGON_VERTICES:
        return f"at most {MAX_POLYGON_VERTICES} vertices", f"<{n} vertices>"
    if n < 3:
        return "a polygon of at least 3 vertices", f"<{n} vertices>"
    v = np.asarray(vertices, dtype=np.float64)
    crossing = self_intersection(v)
    if crossing is not None:
        i, j = crossing
        what = f"a repeated vertex at {i}" if i == j else f"edges {i} and {j} crossing"
        return "a simple polygon (no repeated vertices, no crossing edges)", f"<{what}>"
    area = signed_area(v)
    if not clockwise and area != 0.0:
        return None
    if area >= 0.0:
        return (
            "vertices listed clockwise (interior on the right; Table I numbers vertices that way)",
            "<counter-clockwise>" if area > 0 else "<zero area>",
        )
    return None


def shortened(text: str, limit: int = 60) -> str:
    """`text` for an error message: cut to `limit` characters (a hostile --set or polygon can be megabytes)."""
    return text if len(text) <= limit else text[: limit - 3] + "..."


def count_problem(n: int, most: int = MAX_SAMPLES) -> str | None:
    """Why a count of samples, trials or runs cannot be used, or None (1 ≤ n ≤ `most`)."""
    if n < 1:
        return f"expected an integer ≥ 1, found {n}"
    if n > most:
        return f"expected at most {most:,} (more is hours of work; split it into runs with other seeds), found {n:,}"
    return None
