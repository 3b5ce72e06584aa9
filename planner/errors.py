"""Errors of the planner: one base, `PlannerError`; `InfeasibleError` is a request that has no answer."""

from __future__ import annotations


class PlannerError(Exception):
    """Base of every error the planner raises."""


class InfeasibleError(PlannerError):
    """The request has no answer (no path, no schedule): not a fault, a fact about the task. The command line
    prints it as `tandem: infeasible: …` and exits 2."""


class PathPlanningError(InfeasibleError, ValueError):
    """An infeasible path request: start or goal in collision, outside the workspace, or no path in time."""


class BoundsError(PlannerError, ValueError):
    """A bound that cannot be evaluated for this primitive's geometry."""
