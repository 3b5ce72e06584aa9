"""Where a run is recorded and what its manifest says."""

from __future__ import annotations

import datetime
import re
import subprocess
from pathlib import Path
from typing import Any

from google.protobuf.message import Message as ProtoMessage

from geometry.part import PartGeometry
from logs import foxglove
from logs.recorder import Recorder
from messages.runtime import Plan
from messages.scenario import Scenario
from tandem import __version__

REPO = Path(__file__).resolve().parents[2]


def default_log_path(scenario: Scenario, now: datetime.datetime | None = None) -> Path:
    """`runs/<UTC time>-<scenario>.mcap` under the current directory."""
    t = now or datetime.datetime.now(datetime.UTC)
    # The loader allows no separator in a name; whatever reaches here still stays one file inside runs/.
    safe = re.sub(r"[^A-Za-z0-9_+.-]", "_", scenario.name).lstrip(".") or "scenario"
    return Path("runs") / f"{t.strftime('%Y%m%dT%H%M%SZ')}-{safe}.mcap"


def git_revision() -> str:
    """The repository's commit (with `-dirty` for local changes), or `unknown` outside a checkout."""
    try:
        rev = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=40"],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return rev or "unknown"


def manifest(scenario: Scenario, seed: int, backend: str, speed: float, argv: list[str]) -> dict[str, Any]:
    """The run manifest (MCAP metadata `manifest`)."""
    return {
        "tandem_version": __version__,
        "git_revision": git_revision(),
        "backend": backend,
        "speed": speed,
        "seed": seed,
        "argv": argv,
        "scenario": scenario.to_dict(),
        "planning": scenario.planning.__dict__,
    }


def scene_builder(scenario: Scenario) -> Any:
    """The `/viz/scene` message for a plan: walls, obstacles, path, part outline, the robots' disks."""
    part = PartGeometry.from_spec(scenario.part)
    ws = scenario.workspace
    outline = [(float(x), float(y)) for x, y in part.vertices]

    def build(plan: Plan) -> ProtoMessage:
        return foxglove.scene(
            plan.t_ns,
            ws.bounds_m if ws is not None else None,
            [o.vertices_m for o in ws.obstacles] if ws is not None else [],
            [(p[0], p[1]) for p in plan.path],
            outline,
            [(rid, scenario.robot.radius_m) for rid in scenario.robot_ids],
        )

    return build


def open_recorder(path: Path, scenario: Scenario, seed: int, backend: str, speed: float, argv: list[str]) -> Recorder:
    """A recorder for this run (refuses to overwrite `path`)."""
    return Recorder(path, manifest(scenario, seed, backend, speed, argv), scene=scene_builder(scenario))
