"""Errors of the executor: one base, `ExecutorError`."""

from __future__ import annotations

from planner.errors import InfeasibleError


class ExecutorError(Exception):
    """Base of every error the executor raises."""


class PlanningError(ExecutorError, InfeasibleError, ValueError):
    """No schedule satisfies the constraints (a transition would touch the part, a speed is infeasible …)."""
