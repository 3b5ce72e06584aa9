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
        events = []
        for body in frame.bodies:
            f = self.filters.get(body.name)
            if f is None:
                continue
            event = f.update(frame.t_ns, body.x_m, body.y_m, body.theta_rad)
            if event is not None:
                events.append(event)
        return events

    def estimate(self, name: str, t_ns: int) -> BodyEstimate | None:
        """Newest estimate of body `name` (None before its first sample)."""
        return self.filters[name].estimate(t_ns)

    def sense(self, name: str, t_ns: int, window_s: float) -> BodyEstimate | None:
        """Window-averaged pose of body `name`."""
        return self.filters[name].sense(t_ns, window_s)
