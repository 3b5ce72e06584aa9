"""Synthesis of robust motion primitives for any polygonal part: candidates, coarse-to-fine Monte Carlo, choice.

For each wanted motion of the part (translate along body ±x, ±y; rotate ±) the two-robot pushes that could
produce it are enumerated (`translation_candidates`, `rotation_candidates`): which edge each robot touches,
where on it, its heading, its speed. Geometry alone discards what cannot work (a disk that would overlap the
part or the other robot, an approach that runs through the part, a push whose line of force misses the part's
centre of mass, a contact the start pose error could put off its edge, a rotation the reachable-set bound is
not defined for) and orders the rest by a static score. The Monte Carlo check of Φ
(`planner.robustness.verify_primitive`) then ranks them in stages, few samples for many candidates first, many
samples for the few best last. Every candidate of a stage sees the same samples (the stage's seed and the
motion's name fix them), so they are compared on equal terms, and the result depends on the seed and the
settings only: not on timing, the number of processes or where they run.

Ranking, best first: among the candidates whose pass rate meets the motion's target (in the last round with
its one-sided 95 % bound), the tightest reachable-set box (a tighter box lets a plan push farther inside the
E_p tube); else the most samples passed; then the larger force margin against t_max; then the static order.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import re
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely

from geometry.part import PartGeometry
from geometry.se2 import wrap_angle
from messages.scenario import ContactSpec, PrimitiveKind, PrimitiveSpec, Scenario
from planner.bounds import Box
from planner.primitives import PrimitiveGeometry, primitive_geometry
from planner.robustness import failure_upper_95, verify_primitive
from planner.rollout import PhiLimits

MOTIONS: dict[str, tuple[PrimitiveKind, tuple[float, float], float]] = {
    "x+": ("translation", (1.0, 0.0), 0.0),
    "y+": ("translation", (0.0, 1.0), 0.0),
    "x-": ("translation", (-1.0, 0.0), 0.0),
    "y-": ("translation", (0.0, -1.0), 0.0),
    "theta+": ("rotation", (0.0, 0.0), 1.0),
    "theta-": ("rotation", (0.0, 0.0), -1.0),
}
"""Table I's motions: name → (kind, body-frame push direction of a translation, rotation sense of a rotation).
A translation along any other body direction is named `trDDD`, DDD its angle in whole degrees CCW from the body
x axis (`tr225`); `motion_spec` reads both."""

_DIRECTION_RE = re.compile(r"^tr(\d{3})$")


def motion_spec(motion: str) -> tuple[PrimitiveKind, tuple[float, float], float]:
    """(kind, direction, sense) of a motion name: one of `MOTIONS` or `trDDD` (0 ≤ DDD < 360).

    Raises:
        ValueError: neither.
    """
    if motion in MOTIONS:
        return MOTIONS[motion]
    m = _DIRECTION_RE.match(motion)
    if m is None or int(m.group(1)) >= 360:
        msg = f"motion {motion!r}: expected one of {' '.join(MOTIONS)} or trDDD (a body direction in degrees, 000-359)"
        raise ValueError(msg)
    angle = math.radians(int(m.group(1)))
    axis = {0: (1.0, 0.0), 90: (0.0, 1.0), 180: (-1.0, 0.0), 270: (0.0, -1.0)}.get(int(m.group(1)))
    return "translation", axis or (math.cos(angle), math.sin(angle)), 0.0


def direction_name(angle_rad: float) -> str:
    """The motion name of a translation along body direction `angle_rad` (an axis gets Table I's name)."""
    deg = round(math.degrees(angle_rad)) % 360
    return {0: "x+", 90: "y+", 180: "x-", 270: "y-"}.get(deg, f"tr{deg:03d}")


def part_motions(part: PartGeometry, settings: SearchSettings) -> list[str]:
    """The motions worth searching for `part`: every translation direction its edges allow, both rotations.

    A direction is allowed when some edge's inward normal lies within `max_push_angle_rad` of it (a push off
    the normal by more slides along the edge). Tried: each edge's inward normal, and the body axes; a normal
    within `direction_merge_rad` of an axis or of an earlier normal is that direction already.
    """
    normals = [math.atan2(float(n[1]), float(n[0])) for n in part.edges.inward_normal]
    found: list[float] = []
    for angle in [0.0, 0.5 * math.pi, math.pi, -0.5 * math.pi, *normals]:
        if any(abs(wrap_angle(angle - a)) <= settings.direction_merge_rad for a in found):
            continue
        if any(abs(wrap_angle(angle - n)) <= settings.max_push_angle_rad for n in normals):
            found.append(angle)
    return [direction_name(a) for a in found] + ["theta+", "theta-"]


MAP_FN = Callable[[Callable[[Any], Any], Sequence[Any], Callable[[int], None]], list[Any]]
"""How a stage's candidates are evaluated: (function, items, progress(i)) → results in item order."""


@dataclass(frozen=True)
class Stage:
    """One round of the coarse-to-fine search: `samples` per candidate, then the best `keep` go on."""

    samples: int
    keep: int


@dataclass(frozen=True)
class SearchSettings:
    """What the search tries and how hard.

    Attributes:
        stages: the rounds, coarse to fine; the first round sees at most `screen` candidates.
        screen: candidates of a motion that enter the first round (the best by static score).
        grid_m: spacing of the contact positions along an edge [m].
        headings_rad: the heading offsets tried for a rotation's robots, CCW from the edge's inward normal.
        max_push_angle_rad: a translation's robots push an edge whose inward normal is at most this far from
            the motion's direction (beyond the friction cone the contacts slide).
        translation_speeds_m_s, rotation_speeds_m_s: robot speeds tried (never above Eq. 8's limit).
        min_straddle_m: a translation's two contacts lie at least this far on either side of the COM, across
            the push (else one contact unloads as soon as the supports shift).
        min_arm_m: each robot of a rotation pushes with at least this moment arm about the COM [m].
        approach_m: each robot's straight approach to its contact must be clear of the part for this long.
        robot_clearance_m: the two disks keep at least this gap between them over the push.
        min_pass: translation and rotation pass rates (at the last round) that count as robust.
        shorter_translations_m: a translation not robust at its distance is searched again at each of these.
        direction_merge_rad: translation directions closer than this are one (`part_motions`).
        rotation_speed_ratios: besides equal speeds, a rotation's slower robot tries these shares of the
            faster one's speed; 0 is a pivot (that robot holds still at its contact while the other pushes).
        distances_m: robot travel d of a synthesised translation and rotation [m]. A rotation's d sets how
            far it turns per push; 0.25 m turns the L by about 30–45°, where Table I's 0.5 m turns it ~60° and
            leaves a third of the samples' contacts off their edges or unloaded.
    """

    stages: tuple[Stage, ...] = (Stage(16, 24), Stage(64, 6), Stage(256, 3))
    screen: int = 160
    grid_m: float = 0.05
    headings_rad: tuple[float, ...] = (-0.6, -0.45, -0.3, -0.15, 0.0, 0.15, 0.3, 0.45, 0.6)
    max_push_angle_rad: float = math.radians(35.0)
    translation_speeds_m_s: tuple[float, ...] = (0.1, 0.125)
    rotation_speeds_m_s: tuple[float, ...] = (0.1,)
    min_straddle_m: float = 0.05
    min_arm_m: float = 0.05
    approach_m: float = 0.2
    robot_clearance_m: float = 0.02
    min_pass: tuple[float, float] = (0.98, 0.90)
    distances_m: tuple[float, float] = (1.0, 0.25)
    shorter_translations_m: tuple[float, ...] = (0.5,)
    direction_merge_rad: float = math.radians(10.0)
    rotation_speed_ratios: tuple[float, ...] = (0.5, 0.0)

    def distance_m(self, kind: PrimitiveKind) -> float:
        """Robot travel d of a synthesised primitive of `kind` [m]."""
        return self.distances_m[0] if kind == "translation" else self.distances_m[1]

    def robust_rate(self, kind: PrimitiveKind) -> float:
        """The pass rate a primitive of `kind` needs at the last round."""
        return self.min_pass[0] if kind == "translation" else self.min_pass[1]

    def scaled(self, budget_s: float) -> SearchSettings:
        """These settings with the first round sized for a wall budget of `budget_s` for all six motions.

        The budget is turned into candidates at a fixed rate (what two cores of the reference machine
        evaluate), never by timing the search: the same seed and budget give the same primitives anywhere.
        """
        screen = max(8, int(budget_s * _CANDIDATES_PER_BUDGET_S))
        return dataclasses.replace(self, screen=screen)


# First-round candidates per second of the six-motion budget, measured on the reference machine (2 cores): the
# default budget of 300 s screens 160 per motion.
_CANDIDATES_PER_BUDGET_S = 160.0 / 300.0
DEFAULT_BUDGET_S = 300.0


@dataclass(frozen=True)
class Candidate:
    """One two-robot push for a motion.

    Attributes:
        spec: the primitive (named after the motion).
        static_score: the geometric score the first round is ordered by (larger is better).
    """

    spec: PrimitiveSpec
    static_score: float


@dataclass(frozen=True)
class Evaluation:
    """A candidate's Monte Carlo outcome in one round.

    Attributes:
        index: the candidate's index among the motion's candidates (static order).
        samples: samples N of the round.
        passed: samples that kept Φ at every step.
        failures: first-failure causes.
        outside_bounds: passing samples outside the reachable-set box.
        max_force_N: largest contact force over every sample, step and solution [N].
        box: the reachable-set box at the primitive's distance, None where the bound is undefined.
        bounds_error: why it is undefined.
    """

    index: int
    samples: int
    passed: int
    failures: dict[str, int]
    outside_bounds: int
    max_force_N: float
    box: Box | None
    bounds_error: str | None

    @property
    def pass_rate(self) -> float:
        """passed / samples."""
        return self.passed / self.samples

    @property
    def failure_upper_95(self) -> float:
        """One-sided 95 % upper bound of the failure probability."""
        return failure_upper_95(self.samples - self.passed, self.samples)


@dataclass(frozen=True)
class MotionResult:
    """What the search found for one motion.

    Attributes:
        motion: motion name.
        kind: translation or rotation.
        robust: the chosen primitive reaches the robust pass rate with no outcome outside its box.
        chosen: the best candidate, or None when the motion has no candidate at all.
        evaluation: its last-round outcome.
        runners_up: the next candidates of the last round with their outcomes.
        generated: candidates the geometry admitted; `rejected` counts what it discarded and why.
        rounds: candidates evaluated in each round.
        least_peak_force_N: the smallest largest-force over the first round's candidates that touched the
            part [N].
        pareto: those candidates' non-dominated (pass rate, peak force) pairs, best pass rate first.
        not_robust_at: the longer distances searched first, where the best candidate was not robust, as
            (distance [m], its pass rate).
    """

    motion: str
    kind: PrimitiveKind
    robust: bool
    chosen: Candidate | None
    evaluation: Evaluation | None
    runners_up: tuple[tuple[Candidate, Evaluation], ...]
    generated: int
    rejected: dict[str, int]
    rounds: tuple[int, ...]
    least_peak_force_N: float | None
    pareto: tuple[tuple[float, float], ...]
    not_robust_at: tuple[tuple[float, float], ...] = ()

    def to_json(self, t_max_N: float) -> dict[str, Any]:
        """The `tandem synthesize --json` record of this motion."""

        def row(c: Candidate, e: Evaluation) -> dict[str, Any]:
            return {
                "primitive": spec_json(c.spec),
                "pass_rate": e.pass_rate,
                "failure_upper_95": e.failure_upper_95,
                "samples": e.samples,
                "failures": e.failures,
                "outside_bounds": e.outside_bounds,
                "max_force": e.max_force_N,
                "box": None if e.box is None else e.box.to_json(),
                "bounds_error": e.bounds_error,
            }

        out: dict[str, Any] = {
            "motion": self.motion,
            "kind": self.kind,
            "robust": self.robust,
            "candidates_generated": self.generated,
            "candidates_rejected": self.rejected,
            "candidates_per_round": list(self.rounds),
            "chosen": None if self.chosen is None or self.evaluation is None else row(self.chosen, self.evaluation),
            "runners_up": [row(c, e) for c, e in self.runners_up],
            "not_robust_at": [{"distance_m": d, "pass_rate": rate} for d, rate in self.not_robust_at],
        }
        if not self.robust:
            out["limits"] = {
                "t_max": t_max_N,
                "least_peak_force": self.least_peak_force_N,
                "pareto_pass_rate_vs_peak_force": [list(p) for p in self.pareto],
            }
        return out


def spec_json(spec: PrimitiveSpec) -> dict[str, Any]:
    """A primitive as its Table I columns."""
    return {
        "name": spec.name,
        "kind": spec.kind,
        "distance_m": spec.distance_m,
        "robot1": dataclasses.asdict(spec.robots[0]),
        "robot2": dataclasses.asdict(spec.robots[1]),
    }


def _phi_limit_speed(scenario: Scenario, part: PartGeometry) -> float:
    """Eq. 8's largest part speed at the smallest μ_s [m/s] (the rollout's own limit)."""
    return math.sqrt(PhiLimits.from_scenario(scenario, part, scenario.friction.mu_s_range[1]).speed2_max)


def _start_margin(scenario: Scenario, point: np.ndarray) -> float:
    """How far along its edge the start pose error can move a contact at body point `point` [m]: E_t plus
    E_θ times its distance from the COM. A contact nearer an end than this and the vertex clearance may start
    off its edge."""
    er = scenario.errors
    return scenario.phi.vertex_clearance_m + er.E_t_m + er.E_theta_rad * float(math.hypot(*point))


def _edge_positions(length: float, clearance: float, grid: float) -> list[float]:
    """Contact positions along an edge, `grid` apart, centred, at least `clearance` from both ends."""
    room = length - 2.0 * clearance
    if room < 0.0:
        return []
    count = math.floor(room / grid + 1e-9)
    first = clearance + 0.5 * (room - count * grid)
    return [round(first + i * grid, 6) for i in range(count + 1)]


class _Feasibility:
    """Geometric checks of a robot's start: the disk touches the part at its contact only, and its straight
    approach along the heading is clear of the part."""

    def __init__(self, part: PartGeometry, radius_m: float, approach_m: float) -> None:
        self.polygon = shapely.Polygon(part.vertices)
        self.radius = radius_m
        self.approach = approach_m

    def start_clear(self, centre: np.ndarray, heading: np.ndarray) -> bool:
        back = centre - self.approach * heading
        path = shapely.LineString([tuple(back), tuple(centre)])
        # The disk at its start touches the part at the contact point: distance r up to rounding.
        return bool(self.polygon.distance(path) >= self.radius - 1e-6)


def _robots_apart(prim: PrimitiveGeometry, distance_m: float, gap_m: float, radius_m: float) -> bool:
    """The two disks keep `gap_m` between them while both drive their lines for `distance_m`."""
    t_end = prim.duration_s(distance_m)
    rel0 = prim.start_centres[1] - prim.start_centres[0]
    rel_v = prim.speeds[1] * prim.headings[1] - prim.speeds[0] * prim.headings[0]
    vv = float(rel_v @ rel_v)
    t = 0.0 if vv == 0.0 else min(max(-float(rel0 @ rel_v) / vv, 0.0), t_end)
    closest = rel0 + t * rel_v
    return bool(math.hypot(*closest) >= 2.0 * radius_m + gap_m)


def translation_candidates(
    scenario: Scenario, part: PartGeometry, motion: str, distance_m: float, settings: SearchSettings
) -> tuple[list[Candidate], dict[str, int]]:
    """Every admissible two-robot push translating the part along the motion's direction, best static first.

    Both robots drive the motion's direction u at the same speed, each against an edge whose inward normal
    is within `max_push_angle_rad` of u. Static score: how far the contacts straddle the COM across the push
    (the smaller side), less a little for pushing off the normal.
    """
    _, direction, _ = motion_spec(motion)
    u = np.array(direction)
    lateral = np.array([-u[1], u[0]])
    r = scenario.robot.radius_m
    clear = scenario.phi.vertex_clearance_m + settings.grid_m / 2.0
    e = part.edges
    check = _Feasibility(part, r, settings.approach_m)
    vmax = _phi_limit_speed(scenario, part)
    speeds = [v for v in settings.translation_speeds_m_s if v < vmax]
    rejected = {"near_end": 0, "approach_blocked": 0, "robots_overlap": 0, "no_straddle": 0, "too_fast": 0}
    rejected["too_fast"] = len(settings.translation_speeds_m_s) - len(speeds)
    # (edge, arc, heading angle from the normal, contact lateral coordinate) of every admissible single contact.
    singles: list[tuple[int, float, float, float]] = []
    for k in range(len(e.length)):
        n = e.inward_normal[k]
        phi = math.atan2(float(n[0] * u[1] - n[1] * u[0]), float(n @ u))
        if abs(phi) > settings.max_push_angle_rad:
            continue
        for s in _edge_positions(float(e.length[k]), clear, settings.grid_m):
            p = e.start[k] + s * e.direction[k]
            if min(s, float(e.length[k]) - s) < _start_margin(scenario, p):
                rejected["near_end"] += 1
                continue
            if not check.start_clear(p - r * n, u):
                rejected["approach_blocked"] += 1
                continue
            singles.append((k, s, phi, float(p @ lateral)))
    out: list[Candidate] = []
    for i, (k1, s1, phi1, a1) in enumerate(singles):
        for k2, s2, phi2, a2 in singles[i + 1 :]:
            # Robot 1 is the one on the +lateral side: one row per pair of contacts.
            (ka, sa, pa, aa), (kb, sb, pb, ab) = (
                ((k1, s1, phi1, a1), (k2, s2, phi2, a2)) if a1 >= a2 else ((k2, s2, phi2, a2), (k1, s1, phi1, a1))
            )
            straddle = min(aa, -ab)
            if straddle < settings.min_straddle_m:
                rejected["no_straddle"] += 1
                continue
            for v in speeds:
                spec = PrimitiveSpec(
                    name=motion,
                    kind="translation",
                    robots=(ContactSpec(ka, sa, v, round(pa, 9)), ContactSpec(kb, sb, v, round(pb, 9))),
                    distance_m=distance_m,
                )
                prim = primitive_geometry(part, spec, r)
                if not _robots_apart(prim, distance_m, settings.robot_clearance_m, r):
                    rejected["robots_overlap"] += 1
                    continue
                # Faster pushes shrink the relative velocity error; a hair of preference, not a criterion.
                score = straddle - 0.05 * (abs(pa) + abs(pb)) + 0.01 * v
                out.append(Candidate(spec, score))
    out.sort(key=_static_key)
    return out, rejected


def rotation_candidates(
    scenario: Scenario, part: PartGeometry, motion: str, distance_m: float, settings: SearchSettings
) -> tuple[list[Candidate], dict[str, int]]:
    """Every admissible two-robot push turning the part in the motion's sense, in screening order.

    Four families:
    - `pair`: both robots at one speed on two different edges (any two, parallel or not), each at a heading
      among `headings_rad` off its inward normal, both pushes turning the part the motion's way about the COM
      with an arm of at least `min_arm_m`;
    - `same_edge`: the same on one edge, at two positions;
    - `unequal`: a pair or same-edge push whose slower robot drives at a share `rotation_speed_ratios` of the
      faster one's speed (the outer robot runs faster, keeping both contacts loaded as the part turns);
    - `pivot`: one robot holds still at its contact, pushing along the normal (a fence the part turns
      against), the other pushes with an arm of at least `min_arm_m` about the held contact.
    Static score: the pair's moment about the COM per unit push (about the held contact for a pivot) less
    half their net push. The families are interleaved by rank, so the first round screens the best of each.
    """
    _, _, sense = motion_spec(motion)
    r = scenario.robot.radius_m
    clear = scenario.phi.vertex_clearance_m + settings.grid_m
    e = part.edges
    check = _Feasibility(part, r, settings.approach_m)
    vmax = _phi_limit_speed(scenario, part)
    speeds = [v for v in settings.rotation_speeds_m_s if v < vmax]
    rejected = {"near_end": 0, "approach_blocked": 0, "robots_overlap": 0, "wrong_sense": 0, "too_fast": 0}
    rejected["too_fast"] = len(settings.rotation_speeds_m_s) - len(speeds)
    grid = 2.0 * settings.grid_m  # rotations have two more dimensions: a coarser grid along the edges
    singles: list[tuple[int, float, float, np.ndarray, float, np.ndarray]] = []
    fences: list[tuple[int, float, np.ndarray]] = []
    for k in range(len(e.length)):
        n = e.inward_normal[k]
        for s in _edge_positions(float(e.length[k]), clear, grid):
            p = e.start[k] + s * e.direction[k]
            if min(s, float(e.length[k]) - s) < _start_margin(scenario, p):
                rejected["near_end"] += len(settings.headings_rad)
                continue
            if check.start_clear(p - r * n, n):
                fences.append((k, s, p))
            for phi in settings.headings_rad:
                c, sn = math.cos(phi), math.sin(phi)
                u = np.array([c * n[0] - sn * n[1], sn * n[0] + c * n[1]])
                arm = float(p[0] * u[1] - p[1] * u[0])  # moment of a unit push along u about the COM
                if sense * arm < settings.min_arm_m:
                    rejected["wrong_sense"] += 1
                    continue
                if not check.start_clear(p - r * n, u):
                    rejected["approach_blocked"] += 1
                    continue
                singles.append((k, s, phi, u, abs(arm), p))
    families: dict[str, list[Candidate]] = {"pair": [], "same_edge": [], "unequal": [], "pivot": []}

    def add(family: str, robots: tuple[ContactSpec, ContactSpec], score: float) -> None:
        spec = PrimitiveSpec(name=motion, kind="rotation", robots=robots, distance_m=distance_m)
        prim = primitive_geometry(part, spec, r)
        if not _robots_apart(prim, distance_m, settings.robot_clearance_m, r):
            rejected["robots_overlap"] += 1
            return
        families[family].append(Candidate(spec, score))

    for i, (k1, s1, phi1, u1, arm1, _p1) in enumerate(singles):
        for k2, s2, phi2, u2, arm2, _p2 in singles[i + 1 :]:
            if k1 == k2 and s1 == s2:
                continue
            family = "same_edge" if k1 == k2 else "pair"
            for v in speeds:
                add(
                    family,
                    (ContactSpec(k1, s1, v, phi1), ContactSpec(k2, s2, v, phi2)),
                    arm1 + arm2 - 0.5 * math.hypot(*(u1 + u2)),
                )
                for ratio in settings.rotation_speed_ratios:
                    if ratio <= 0.0:
                        continue
                    # The robot with the longer arm runs faster: it has the farther to go as the part turns.
                    (fa, fb) = (1.0, ratio) if arm1 >= arm2 else (ratio, 1.0)
                    score = fa * arm1 + fb * arm2 - 0.5 * math.hypot(*(fa * u1 + fb * u2))
                    add(
                        "unequal",
                        (
                            ContactSpec(k1, s1, v, phi1) if fa == 1.0 else ContactSpec(k1, s1, round(v * fa, 9), phi1),
                            ContactSpec(k2, s2, v, phi2) if fb == 1.0 else ContactSpec(k2, s2, round(v * fb, 9), phi2),
                        ),
                        score,
                    )
    if 0.0 in settings.rotation_speed_ratios:
        for k1, s1, phi1, u1, _arm, p1 in singles:
            for kf, sf, pf in fences:
                if kf == k1 and sf == s1:
                    continue
                about = float((p1 - pf)[0] * u1[1] - (p1 - pf)[1] * u1[0])  # the push's moment about the fence
                if sense * about < settings.min_arm_m:
                    rejected["wrong_sense"] += 1
                    continue
                for v in speeds:
                    add("pivot", (ContactSpec(k1, s1, v, phi1), ContactSpec(kf, sf, 0.0, 0.0)), abs(about) - 0.5)
    for members in families.values():
        members.sort(key=_static_key)
    out = [c for rank in itertools.zip_longest(*families.values()) for c in rank if c is not None]
    return out, rejected


def _static_key(c: Candidate) -> tuple[float, str]:
    # Ties broken by the row itself, so the order never depends on the enumeration's.
    return (-c.static_score, repr(c.spec.robots))


def box_size(box: Box, part: PartGeometry) -> float:
    """A box's extent as one length: its x and y widths plus its θ width at the part's circumradius [m]."""
    return (box.x[1] - box.x[0]) + (box.y[1] - box.y[0]) + part.circumradius_m * (box.theta[1] - box.theta[0])


def stage_seed(seed: int, motion: str, stage: int) -> int:
    """The seed of one round of one motion (every candidate of the round shares its samples)."""
    state = np.random.SeedSequence([seed, zlib.crc32(motion.encode("ascii")), stage]).generate_state(1)
    return int(state[0])


def evaluate_candidate(
    scenario: Scenario, samples: int, seed: int, envelopes: bool, item: tuple[int, PrimitiveSpec]
) -> Evaluation:
    """One work item: the Monte Carlo check of candidate `item` = (index, primitive) at `samples` samples.

    `envelopes`: build the Monte Carlo bound of a rotation without a kinematic one (the last round only).
    """
    index, spec = item
    trial = dataclasses.replace(scenario, primitives=(spec,))
    v = verify_primitive(trial, spec.name, samples, seed, envelopes=envelopes)
    return Evaluation(
        index=index,
        samples=samples,
        passed=v.passed,
        failures=dict(v.failures),
        outside_bounds=v.outside_bounds,
        max_force_N=v.max_force_N,
        box=v.bounds,
        bounds_error=v.bounds_error,
    )


def _rank_key(part: PartGeometry, t_max_N: float, target: float, last: bool) -> Callable[[Evaluation], Any]:
    """Best first: a bound no sample leaves; then, among the candidates good enough for the target, the
    tightest box; then the most samples passed; then the tighter box and the larger force margin.

    Good enough: in an early round, at most the target's share of failures; in the last round, a one-sided
    95 % upper bound of the failure probability within it (so the box decides only among candidates whose pass
    rate is not luck of the samples). Where no candidate is good enough, the pass rate decides alone.
    """

    def key(ev: Evaluation) -> tuple[bool, bool, float, int, float, float, int]:
        unbounded = ev.box is None or ev.outside_bounds > 0
        size = math.inf if ev.box is None else round(box_size(ev.box, part), 9)
        failures = ev.samples - ev.passed
        good = (
            ev.failure_upper_95 <= 1.0 - target if last else failures <= math.floor((1.0 - target) * ev.samples + 1e-9)
        )
        margin = t_max_N - ev.max_force_N
        return (unbounded, not good, size if good else 0.0, -ev.passed, size, -round(margin, 9), ev.index)

    return key


def _count(done: Callable[[int], None], samples: int, _item: int) -> None:
    done(samples)


def _pareto(evals: Sequence[Evaluation]) -> tuple[tuple[float, float], ...]:
    """Non-dominated (pass rate, peak force): no other candidate passes more with no larger force."""
    best: list[tuple[float, float]] = []
    for ev in sorted(evals, key=lambda e: (-e.pass_rate, e.max_force_N)):
        if not best or ev.max_force_N < best[-1][1]:
            best.append((ev.pass_rate, ev.max_force_N))
    return tuple(best)


def synthesize_motion(
    scenario: Scenario,
    part: PartGeometry,
    motion: str,
    seed: int,
    settings: SearchSettings,
    map_fn: MAP_FN,
    progress: Callable[[int], None] | None = None,
    candidates: tuple[list[Candidate], dict[str, int]] | None = None,
) -> MotionResult:
    """The best primitive for `motion`, by the coarse-to-fine Monte Carlo search.

    Args:
        scenario: the cell: part, uncertainty set, Φ.
        part: its part geometry.
        motion: a name of `MOTIONS`.
        seed: fixes every round's samples (with the motion's name and the round).
        settings: what is tried and how hard.
        map_fn: evaluates a round's candidates (here, in processes or on a cluster), results in item order.
        progress: called with the candidate-samples of each candidate evaluated.
        candidates: `motion_candidates`' result, when the caller has it already.
    """
    kind = motion_spec(motion)[0]
    result = _search(scenario, part, motion, seed, settings, map_fn, progress, candidates)
    if result.robust or kind != "translation":
        return result
    # Not robust at full length (a contact that runs off a short edge over 1 m, say): the same search at the
    # shorter lengths, the first robust one kept; the tracker pushes at most that far.
    tried = [(settings.distance_m(kind), result.evaluation.pass_rate if result.evaluation else 0.0)]
    for d in settings.shorter_translations_m:
        shorter = dataclasses.replace(settings, distances_m=(d, settings.distances_m[1]))
        again = _search(scenario, part, motion, seed, shorter, map_fn, progress, None)
        if again.robust:
            return dataclasses.replace(again, not_robust_at=tuple(tried))
        tried.append((d, again.evaluation.pass_rate if again.evaluation else 0.0))
    return dataclasses.replace(result, not_robust_at=tuple(tried[1:]))


def _search(
    scenario: Scenario,
    part: PartGeometry,
    motion: str,
    seed: int,
    settings: SearchSettings,
    map_fn: MAP_FN,
    progress: Callable[[int], None] | None,
    candidates: tuple[list[Candidate], dict[str, int]] | None,
) -> MotionResult:
    """One coarse-to-fine search of `motion` at the settings' distance."""
    kind = motion_spec(motion)[0]
    pool, rejected = candidates or motion_candidates(scenario, part, motion, settings)
    done = progress or (lambda _n: None)
    if not pool:
        return MotionResult(motion, kind, False, None, None, (), 0, rejected, (), None, ())
    target = settings.robust_rate(kind)
    alive = list(range(min(settings.screen, len(pool))))
    rounds: list[int] = []
    first: list[Evaluation] = []
    ranked: list[Evaluation] = []
    for k, stage in enumerate(settings.stages):
        last = k == len(settings.stages) - 1
        fn = functools.partial(evaluate_candidate, scenario, stage.samples, stage_seed(seed, motion, k), last)
        step = functools.partial(_count, done, stage.samples)
        evals: list[Evaluation] = map_fn(fn, [(i, pool[i].spec) for i in alive], step)
        rounds.append(len(alive))
        if k == 0:
            first = evals
        ranked = sorted(evals, key=_rank_key(part, scenario.phi.t_max_N, target, last))
        alive = [ev.index for ev in ranked[: stage.keep]]
    best = ranked[0]
    robust = best.pass_rate >= settings.robust_rate(kind) and best.outside_bounds == 0 and best.box is not None
    runners = tuple((pool[ev.index], ev) for ev in ranked[1:3])
    return MotionResult(
        motion=motion,
        kind=kind,
        robust=robust,
        chosen=pool[best.index],
        evaluation=best,
        runners_up=runners,
        generated=len(pool),
        rejected=rejected,
        rounds=tuple(rounds),
        # Over the candidates that pushed at all (one whose robots missed the part has no force to report).
        least_peak_force_N=min((ev.max_force_N for ev in first if ev.max_force_N > 0.0), default=None),
        pareto=_pareto([ev for ev in first if ev.max_force_N > 0.0]),
    )


def motion_candidates(
    scenario: Scenario, part: PartGeometry, motion: str, settings: SearchSettings
) -> tuple[list[Candidate], dict[str, int]]:
    """The admissible candidates of `motion`, best static first, and the counts of what was discarded."""
    kind = motion_spec(motion)[0]
    d = settings.distance_m(kind)
    if kind == "translation":
        return translation_candidates(scenario, part, motion, d, settings)
    return rotation_candidates(scenario, part, motion, d, settings)


def planned_work(settings: SearchSettings, pool_size: int) -> int:
    """Candidate-samples a motion's search evaluates (for a progress bar)."""
    alive = min(settings.screen, pool_size)
    total = 0
    for stage in settings.stages:
        total += alive * stage.samples
        alive = min(alive, stage.keep)
    return total
