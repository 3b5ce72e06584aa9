"""Pictures of a task: the workspace, the planned path, the part along it and each push's bounds (the paper's
Fig. 10), and the true part trajectories of simulated runs."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from geometry.part import PartGeometry
from geometry.se2 import compose, transform_points
from messages.scenario import Scenario
from tandem.lockstep.trials import RunResult
from tandem.task.model import TaskModel
from tandem.task.nominal_plan import NominalPlan


def _axes(scenario: Scenario, model: TaskModel, title: str) -> tuple[Any, Any]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon as Patch
    from matplotlib.patches import Rectangle

    ws = scenario.workspace
    assert ws is not None
    assert scenario.task is not None
    xmin, ymin, xmax, ymax = ws.bounds_m
    fig, ax = plt.subplots(figsize=(10.0, 10.0 * (ymax - ymin) / (xmax - xmin) + 0.6))
    ax.add_patch(Rectangle((xmin, ymin), xmax - xmin, ymax - ymin, fill=False, lw=2.0, color="black"))
    for ob in ws.obstacles:
        ax.add_patch(Patch(np.array(ob.vertices_m), closed=True, color="0.55"))
        v = np.array(ob.vertices_m)
        if float(np.min(np.ptp(v, axis=0))) > 0.5:  # names of thin walls would not fit
            c = np.mean(v, axis=0)
            ax.text(c[0], c[1], ob.name, ha="center", va="center", fontsize=7, color="white")
    states = np.array(model.path.states)
    ax.plot(states[:, 0], states[:, 1], "-", color="tab:blue", lw=1.5, label=f"path ({model.path.planner})")
    ax.plot(states[:, 0], states[:, 1], "o", color="tab:blue", ms=3)
    part = PartGeometry.from_spec(scenario.part)
    for pose, color, label in ((scenario.task.start, "tab:green", "start"), (scenario.task.goal, "tab:red", "goal")):
        ax.add_patch(Patch(_outline(part, pose), closed=True, fill=False, lw=2.0, color=color, label=label))
    ax.set_xlim(xmin - 0.2, xmax + 0.2)
    ax.set_ylim(ymin - 0.2, ymax + 0.2)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    return fig, ax


def _outline(part: PartGeometry, pose: Sequence[float]) -> Any:
    return transform_points(np.asarray(pose, dtype=np.float64), part.vertices)


def plot_plan(path: Path, scenario: Scenario, model: TaskModel, plan: NominalPlan) -> None:
    """The nominal plan: part outline at every push start and each push's COM bounds box, over the path."""
    from matplotlib.patches import Polygon as Patch

    fig, ax = _axes(scenario, model, f"{scenario.name}: nominal plan, {len(plan.steps)} primitives ({plan.outcome})")
    part = PartGeometry.from_spec(scenario.part)
    labelled: set[str] = set()
    for step in plan.steps:
        a = step.action
        ax.add_patch(Patch(_outline(part, a.start), closed=True, fill=False, lw=0.6, color="0.35", alpha=0.6))
        b = a.box
        corners = [
            compose(a.start, (*b.to_start(x, y), 0.0))
            for x, y in ((b.x[0], b.y[0]), (b.x[1], b.y[0]), (b.x[1], b.y[1]), (b.x[0], b.y[1]))
        ]
        kind = "advance" if a.mode == "advance" else "correction"
        ax.add_patch(
            Patch(
                np.array([c[:2] for c in corners]),
                closed=True,
                fill=True,
                alpha=0.35,
                color="tab:orange" if kind == "advance" else "tab:purple",
                label=None if kind in labelled else f"{kind} bounds (COM)",
            )
        )
        labelled.add(kind)
    ax.legend(loc="upper left", fontsize=8)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)


def plot_runs(path: Path, scenario: Scenario, model: TaskModel, results: Sequence[RunResult]) -> None:
    """True part trajectories of every run over the path and its E_p tube."""
    from shapely.geometry import LineString

    fig, ax = _axes(scenario, model, f"{scenario.name}: {len(results)} simulated runs")
    assert scenario.task is not None
    tube = LineString([s[:2] for s in model.path.states]).buffer(scenario.task.E_p_m)
    xs, ys = tube.exterior.xy
    ax.fill(xs, ys, color="tab:blue", alpha=0.12, label=f"E_p tube ({scenario.task.E_p_m:g} m)")
    for r in results:
        if r.trajectory.size:
            ax.plot(r.trajectory[:, 0], r.trajectory[:, 1], "-", lw=0.6, color="tab:green" if r.success else "tab:red")
    ax.legend(loc="upper left", fontsize=8)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
