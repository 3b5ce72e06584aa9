"""All bodies of a cell: tracker frames in, per-body estimates and events out."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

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


def marker_offsets(scenario: Scenario) -> dict[str, tuple[float, float, float]]:
    """Each calibrated body's marker pose in its own frame (`[calibration.<body>]`), the uncalibrated left out."""
    return {c.body: c.marker for c in scenario.calibration if c.marker != (0.0, 0.0, 0.0)}


class CellEstimator:
    """One `BodyFilter` per tracked body."""

    def __init__(
        self,
        names: Iterable[str],
        limits: FilterLimits,
        markers: Mapping[str, tuple[float, float, float]] | None = None,
    ) -> None:
        """Args: `markers`: a body's calibrated marker pose in its frame (`marker_offsets`): the tracker's pose of
        the marker is taken back to the body's frame before it is filtered. Left out: the marker is the frame."""
        self.filters = {name: BodyFilter(name, limits) for name in names}
        # Per body: the marker's inverse (x, y, θ): body = marker pose ∘ marker⁻¹.
        self._unmark: dict[str, tuple[float, float, float]] = {}
        for name, (mx, my, mth) in (markers or {}).items():
            c, s = math.cos(mth), math.sin(mth)
            self._unmark[name] = (-(c * mx + s * my), s * mx - c * my, -mth)

    def update(self, frame: TrackerFrame) -> list[Event]:
        """Feed one frame; returns the events it raised (outliers, re-acquisitions)."""
        return self.update_samples(frame.t_ns, [(b.name, b.x_m, b.y_m, b.theta_rad) for b in frame.bodies])

    def update_samples(self, t_ns: int, bodies: Iterable[tuple[str, float, float, float]]) -> list[Event]:
        """`update` with the frame's bodies as (name, x, y, θ): the lockstep's path, which builds no frames."""
        events = []
        filters = self.filters
        unmark = self._unmark
        for name, x, y, th in bodies:
            f = filters.get(name)
            if f is None:
                continue
            if unmark and name in unmark:
                ux, uy, uth = unmark[name]
                cth, sth = math.cos(th), math.sin(th)
                event = f.update(t_ns, x + cth * ux - sth * uy, y + sth * ux + cth * uy, th + uth)
            else:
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
