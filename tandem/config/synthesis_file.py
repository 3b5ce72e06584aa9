"""The scenario file `tandem synthesize` writes: it `extends` the input and holds the synthesised Table I.

Every other command reads it unchanged (`--scenario FILE.toml`). Floats are written with `repr`, so what is
read back is bit for bit what was verified. A motion that is not robust is written with a comment saying so, and
its pass rate, never silently.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path

from messages.scenario import PrimitiveSpec, Scenario
from planner.synthesis import MotionResult
from tandem.config.scenario_file import parse_override
from tandem.config.shipped import is_shipped


def toml_value(value: object) -> str:
    """A parsed `--set` value written back as TOML."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return (
            repr(value) if math.isfinite(value) else ("nan" if math.isnan(value) else ("inf" if value > 0 else "-inf"))
        )
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string: the same escapes
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{json.dumps(k)} = {toml_value(v)}" for k, v in value.items()) + " }"
    msg = f"cannot write {value!r} as TOML"
    raise TypeError(msg)


def carried_overrides(overrides: Sequence[str]) -> list[tuple[str, str]]:
    """The `--set` texts as (dotted TOML key, TOML value), or a ValueError naming one that indexes an array
    (arrays are replaced whole by `extends`, so `key[i]=…` has no dotted-key form)."""
    lines = []
    for item in overrides:
        key, value = parse_override(item)
        if "[" in key:
            msg = f"--set {item}: an array item cannot be carried into the synthesised file; edit the input instead"
            raise ValueError(msg)
        lines.append((key, toml_value(value)))
    return lines


def _row(spec: PrimitiveSpec) -> list[str]:
    lines = [
        "[[primitives]]",
        f'name = "{spec.name}"',
        f'kind = "{spec.kind}"',
        f"distance_m = {spec.distance_m!r}",
    ]
    for j, r in enumerate(spec.robots, start=1):
        lines.append(
            f"robot{j} = {{ vertex = {r.vertex}, s_m = {r.s_m!r}, v_m_s = {r.v_m_s!r}, phi_rad = {r.phi_rad!r} }}"
        )
    return lines


def _summary(result: MotionResult) -> str:
    ev = result.evaluation
    if result.chosen is None or ev is None:
        return f"# {result.motion}: NO CANDIDATE: the geometry admits no push for this motion; the input's row is kept"
    verdict = "robust" if result.robust else "NOT ROBUST"
    box = (
        "no bound"
        if ev.box is None
        else (
            f"box x [{ev.box.x[0]:+.3f}, {ev.box.x[1]:+.3f}] m, y [{ev.box.y[0]:+.3f}, {ev.box.y[1]:+.3f}] m, "
            f"θ [{math.degrees(ev.box.theta[0]):+.1f}, {math.degrees(ev.box.theta[1]):+.1f}]°"
            + (f" (x along the push, {math.degrees(ev.box.frame_rad):.0f}°)" if ev.box.frame_rad else "")
        )
    )
    return (
        f"# {result.motion}: {verdict}: {ev.passed}/{ev.samples} samples kept Φ (failure ≤ "
        f"{100.0 * ev.failure_upper_95:.1f} % at 95 %), peak force {ev.max_force_N:.2f} N; {box}"
    )


def extends_reference(source: Path, out: Path) -> str:
    """What a scenario written to `out` says in `extends` to build on `source`: its path relative to `out`'s
    directory, or a shipped scenario's name when `out` lies outside the package (so the file keeps working when
    Tandem is reinstalled elsewhere)."""
    if is_shipped(source) and not is_shipped(out):
        return source.stem
    return os.path.relpath(source.resolve(), out.resolve().parent)


def synthesized_scenario_text(
    scenario: Scenario,
    source: Path,
    out: Path,
    results: Sequence[MotionResult],
    overrides: Sequence[str],
    seed: int,
    samples: int,
) -> str:
    """The TOML of the synthesised scenario.

    Args:
        scenario: the input scenario (its primitives fill the motions not synthesised).
        source: the input file (the output `extends` it, by a path relative to the output's directory; a shipped
            scenario by its name unless the output lies beside it).
        out: where the text will be written.
        results: the synthesised motions.
        overrides: the `--set` texts the search ran with (written as dotted keys, so the file means the same).
        seed: the search's seed.
        samples: samples of the search's last round.
    """
    chosen = {r.motion: r.chosen.spec for r in results if r.chosen is not None}
    base = extends_reference(source, out)
    lines = [
        f"# Robust primitives for {scenario.name}, synthesised by `tandem synthesize` (seed {seed}, {samples} samples",
        "# per candidate in the last round). Check them with a seed the search did not use:",
        f"#   tandem verify --scenario {out} --samples 1000 --seed 12345",
        *(_summary(r) for r in results),
        "",
    ]
    top = {
        "schema_version": "1",
        "extends": json.dumps(base),
        "name": json.dumps(f"{scenario.name}_synth"),
        "description": json.dumps(f"{scenario.name} with primitives synthesised by tandem synthesize (seed {seed})"),
    }
    carried = carried_overrides(overrides)
    # A --set of one of these keys replaces it (TOML allows a key once).
    for key, _ in carried:
        top.pop(key, None)
    lines.extend(f"{k} = {v}" for k, v in top.items())
    if carried:
        lines.append("# The search ran with these --set values; they hold here too.")
        lines.extend(f"{k} = {v}" for k, v in carried)
    lines.append("")
    # The input's order, then any motion it did not have; its rows for motions not synthesised are kept.
    names = [p.name for p in scenario.primitives] + [
        m for m in chosen if m not in {p.name for p in scenario.primitives}
    ]
    by_name = {p.name: p for p in scenario.primitives}
    for name in names:
        spec = chosen.get(name, by_name.get(name))
        if spec is None:
            continue
        if name not in chosen:
            lines.append(f"# {name}: not synthesised; the input's row")
        lines.extend(_row(spec))
        lines.append("")
    return "\n".join(lines)
