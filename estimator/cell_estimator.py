"""All bodies of a cell: tracker frames in, per-body estimates and events out."""

from __future__ import annotations

from collections.abc import Iterable

from estimator.body_filter import BodyEstimate, BodyFilter, FilterLimits
from messages.control import Event
from messages.scenario import Scenario
from messages.tracker import TrackerFrame


def filter_limits(scenario: Scenario) -> FilterLimits:
    """Gates from the scenario: the control section's limits and the sensing error bounds."""
    c, e = scenario.control, scenario.errors
    return FilterLimits(
        max_speed_m_s=c.max_body_speed_m_s,
        max_spin_rad_s=c.max_body_spin_rad_s,
        position_noise_m=e.E_t_m,
        angle_noise_rad=e.E_theta_rad,
        stale_after_s=c.stale_after_s,
        history_s=max(2.0, 2.0 * c.sense_window_s),
    )


class CellEstimator:
    """One `BodyFilter` per tracked body."""

    def __init__(self, names: Iterable[str], limits: FilterLimits) -> None:
        self.filters = {name: BodyFilter(name, limits) for name in names}

    def update(self, frame: TrackerFrame) -> list[Event]:
        """Feed one frame; returns the events it raised (outliers, re-acquisitions)."""
        return self.update_samples(frame.t_ns, [(b.name, b.x_m, b.y_m, b.theta_rad) for b in frame.bodies])

    def update_samples(self, t_ns: int, bodies: Iterable[tuple[str, float, float, float]]) -> list[Event]:
        """`update` with the frame's bodies as (name, x, y, θ): the lockstep's path, which builds no frames."""
        events = []
        filters = self.filters
        for name, x, y, th in bodies:
            f = filters.get(name)
            if f is None:
                continue
            event = f.update(t_ns, x, y, th)
            if event is not None:
                events.append(event)
        return events

    def estimate(self, name: str, t_ns: int) -> BodyEstimate | None:
        """Newest estimate of body `name` (None before its first sample)."""
        return self.filters[name].estimate(t_ns)

    def newest_pose(self, name: str, t_ns: int) -> tuple[float, float, float, bool] | None:
        """(x, y, θ, stale) of body `name`'s newest estimate, without its velocity (None before its first sample)."""
        return self.filters[name].newest_pose(t_ns)

    def sense(self, name: str, t_ns: int, window_s: float) -> BodyEstimate | None:
        """Window-averaged pose of body `name`."""
        return self.filters[name].sense(t_ns, window_s)
