"""Primitive synthesis: the candidates the geometry admits, a search that depends on its seed only, honest
reporting of a motion no candidate makes robust, and a scenario file that reads back bit for bit."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from geometry.part import PartGeometry
from messages.scenario import Scenario
from planner.bounds import facing_edges
from planner.primitives import primitive_geometry
from planner.synthesis import (
    MOTIONS,
    SearchSettings,
    Stage,
    direction_name,
    motion_candidates,
    motion_spec,
    part_motions,
    rotation_candidates,
    synthesize_motion,
    translation_candidates,
)
from tandem.compute.work_pool import map_items
from tandem.config.scenario_file import load_scenario
from tandem.config.shipped import SHIPPED_DIR
from tandem.config.synthesis_file import carried_overrides, synthesized_scenario_text

TINY = SearchSettings(stages=(Stage(8, 3), Stage(16, 1)), screen=6)


def _mapper(jobs: int) -> Callable[[Callable[[Any], Any], Sequence[Any], Callable[[int], None]], list[Any]]:
    def run(fn: Callable[[Any], Any], items: Sequence[Any], done: Callable[[int], None]) -> list[Any]:
        return map_items(fn, items, jobs, None, done)

    return run


@pytest.fixture(scope="module")
def part(scenario: Scenario) -> PartGeometry:
    return PartGeometry.from_spec(scenario.part)


def test_x_plus_candidates_push_the_left_edge_with_contacts_on_both_sides_of_the_com(
    scenario: Scenario, part: PartGeometry
) -> None:
    settings = SearchSettings()
    cands, _ = translation_candidates(scenario, part, "x+", 1.0, settings)
    assert cands
    r = scenario.robot.radius_m
    for c in cands:
        prim = primitive_geometry(part, c.spec, r)
        # The L's only edge facing +x within the friction cone is the 1 m left edge (edge 5).
        assert [rc.vertex for rc in c.spec.robots] == [5, 5]
        np.testing.assert_allclose(prim.headings, [[1.0, 0.0], [1.0, 0.0]], atol=1e-12)
        lateral = prim.points[:, 1]  # across the push, COM at 0
        assert lateral[0] >= settings.min_straddle_m
        assert lateral[1] <= -settings.min_straddle_m
        assert math.dist(*prim.start_centres) >= 2 * r + settings.robot_clearance_m
        for rc in c.spec.robots:
            assert scenario.phi.vertex_clearance_m <= rc.s_m <= 1.0 - scenario.phi.vertex_clearance_m
    scores = [c.static_score for c in cands]
    assert scores == sorted(scores, reverse=True)


@pytest.mark.parametrize("motion", ["theta+", "theta-"])
def test_rotation_candidates_turn_the_part_the_asked_way(scenario: Scenario, part: PartGeometry, motion: str) -> None:
    cands, rejected = rotation_candidates(scenario, part, motion, 0.25, SearchSettings())
    assert len(cands) > 100
    assert rejected["wrong_sense"] > 0
    sense = MOTIONS[motion][2]
    families = {"pair": 0, "same_edge": 0, "unequal": 0, "pivot": 0}
    for c in cands[:400]:
        prim = primitive_geometry(part, c.spec, scenario.robot.radius_m)
        arms = prim.points[:, 0] * prim.headings[:, 1] - prim.points[:, 1] * prim.headings[:, 0]
        moving = prim.speeds > 0.0
        if not np.all(moving):
            # A pivot: the pusher turns the part the asked way about the held contact.
            held, pusher = int(np.argmin(prim.speeds)), int(np.argmax(prim.speeds))
            lever = prim.points[pusher] - prim.points[held]
            about = lever[0] * prim.headings[pusher][1] - lever[1] * prim.headings[pusher][0]
            assert sense * about >= 0.05
            np.testing.assert_allclose(prim.headings[held], prim.normals[held])
            families["pivot"] += 1
            continue
        assert np.all(sense * arms >= 0.05)
        assert prim.rotation_sign == sense
        if prim.speeds[0] != prim.speeds[1]:
            # The faster robot is the one with the longer arm.
            assert abs(arms[int(np.argmax(prim.speeds))]) >= abs(arms[int(np.argmin(prim.speeds))])
            families["unequal"] += 1
        else:
            families["same_edge" if prim.edges[0] == prim.edges[1] else "pair"] += 1
    # The families are interleaved: the first round screens the best of each.
    assert min(families.values()) >= 50, families


def test_the_search_depends_on_its_seed_only_not_on_the_processes(scenario: Scenario, part: PartGeometry) -> None:
    one = synthesize_motion(scenario, part, "x-", 3, TINY, _mapper(1))
    two = synthesize_motion(scenario, part, "x-", 3, TINY, _mapper(2))
    assert one.to_json(5.0) == two.to_json(5.0)
    assert one.rounds == (6, 3)
    other = synthesize_motion(scenario, part, "x-", 4, TINY, _mapper(1))
    # Another seed draws other samples: the chosen primitive's sample record differs somewhere.
    assert other.evaluation is not None
    assert one.evaluation is not None
    assert (other.evaluation.failures, other.evaluation.max_force_N) != (
        one.evaluation.failures,
        one.evaluation.max_force_N,
    )


def test_a_motion_no_candidate_makes_robust_is_reported_with_what_limits_it(scenario: Scenario) -> None:
    weak = dataclasses.replace(scenario, phi=dataclasses.replace(scenario.phi, t_max_N=0.5))
    part = PartGeometry.from_spec(weak.part)
    result = synthesize_motion(weak, part, "y+", 0, TINY, _mapper(1))
    record = result.to_json(0.5)
    assert record["robust"] is False
    assert record["chosen"]["failures"]["force"] > 0
    limits = record["limits"]
    # Pushing 2.5 kg at μ_s up to 0.1 takes ~1 N per robot: no candidate stays under 0.5 N.
    assert limits["least_peak_force"] > 0.5
    front = limits["pareto_pass_rate_vs_peak_force"]
    assert front
    assert [p[0] for p in front] == sorted((p[0] for p in front), reverse=True)
    assert [p[1] for p in front] == sorted((p[1] for p in front), reverse=True)


def test_the_written_scenario_reads_back_the_chosen_primitives_bit_for_bit(
    scenario: Scenario, part: PartGeometry, tmp_path: Path
) -> None:
    results = [synthesize_motion(scenario, part, m, 1, TINY, _mapper(1)) for m in ("y-", "theta+")]
    source = SHIPPED_DIR / "l_shape.toml"
    out = tmp_path / "synth.toml"
    overrides = ["phi.t_max_N=6", 'description="tuned"']
    out.write_text(synthesized_scenario_text(scenario, source, out, results, overrides, 1, 16))
    loaded = load_scenario(out)
    for r in results:
        assert r.chosen is not None
        assert loaded.primitive(r.motion) == r.chosen.spec
    # The motions not synthesised keep the input's rows; the --set values hold in the file.
    for name in ("x+", "y+", "x-", "theta-"):
        assert loaded.primitive(name) == scenario.primitive(name)
    assert loaded.phi.t_max_N == 6.0
    assert loaded.description == "tuned"
    assert loaded.name == "l_shape_synth"
    text = out.read_text()
    assert "theta+: NOT ROBUST" in text or "theta+: robust" in text
    # Written outside the package, the file extends the shipped input by name (it survives a reinstall elsewhere).
    assert 'extends = "l_shape"' in text
    beside = synthesized_scenario_text(scenario, source, SHIPPED_DIR / "x_synth.toml", results, (), 1, 16)
    assert 'extends = "l_shape.toml"' in beside


def test_an_array_item_override_cannot_be_carried_into_the_file() -> None:
    assert carried_overrides(["phi.t_max_N=6"]) == [("phi.t_max_N", "6")]
    with pytest.raises(ValueError, match=r"array item"):
        carried_overrides(["workspace.obstacles[0].name=x"])


def test_every_motion_has_candidates_on_the_l(scenario: Scenario, part: PartGeometry) -> None:
    for motion in MOTIONS:
        cands, _ = motion_candidates(scenario, part, motion, SearchSettings())
        assert cands, motion


def test_motion_names_read_as_directions() -> None:
    assert motion_spec("x-") == MOTIONS["x-"]
    kind, direction, sense = motion_spec("tr225")
    assert kind == "translation"
    assert sense == 0.0
    np.testing.assert_allclose(direction, (-math.sqrt(0.5), -math.sqrt(0.5)))
    assert motion_spec("tr090")[1] == (0.0, 1.0)
    for bad in ("tr360", "tr45", "x", "theta"):
        with pytest.raises(ValueError, match="trDDD"):
            motion_spec(bad)
    assert direction_name(math.radians(225.0)) == "tr225"
    assert direction_name(-0.5 * math.pi) == "y-"


def test_a_triangle_gets_a_push_along_each_edge_normal_and_rotations_on_edges_at_an_angle() -> None:
    """A right triangle with its legs on the axes: Table I's family gave it x+ and y+ only."""
    tri = load_scenario(SHIPPED_DIR / "triangle.toml")
    part = PartGeometry.from_spec(tri.part)
    settings = SearchSettings()
    motions = part_motions(part, settings)
    # x- and y- are off every edge normal by 45° (> the 35° a push may be off the normal): not offered.
    assert motions == ["x+", "y+", "tr225", "theta+", "theta-"]
    # The three directions span the plane: every direction is a positive combination of them.
    angles = [0.0, 90.0, 225.0]
    gaps = sorted((b - a) % 360.0 for a, b in zip(angles, angles[1:] + angles[:1], strict=True))
    assert max(gaps) < 180.0
    for motion in motions:
        cands, rejected = motion_candidates(tri, part, motion, settings)
        assert cands, (motion, rejected)
    # No edges are parallel: every rotation candidate's edges meet at an angle, or one edge is pushed twice.
    cands, _ = motion_candidates(tri, part, "theta+", settings)
    assert not any(facing_edges(primitive_geometry(part, c.spec, tri.robot.radius_m)) for c in cands)
