"""The tracker's heading bias for the part, learned from the pushes themselves.

A tracker's heading of the part is off by a constant (a marker's mounting, the part's drawing frame against its
markers: up to E_θ) besides its jitter. The robots are placed for a push in the *sensed* frame, so with a bias b
they stand on a line turned by −b against the part's edge: the first robot to touch pushes alone until the
other touches, and the push ends with the edge aligned with the robots' line. Every translation then turns
the part by b, and the tracker, still reading b too much, sees the heading ratchet by b per push, the same way
every time; correcting it with rotation primitives that move the part (a pivot) can chase it for ever.

A translation whose two contacts lie on parallel edges (one edge, or two parallel ones) fixes the part's
heading to the robots' line when both contacts hold. So each such push measures b: the heading sensed after
it, less the heading the robots were placed for. `HeadingBias` keeps the median of those measurements (a
push whose contact slid or unloaded turns the part by its own mechanics, which the median outvotes) and the
robots are placed for the sensed heading less that median. The tracker's own pose (the goal test, the
path's tube) is left as sensed: the bias estimate includes the robots' own tracking offsets, so it says
where to put the robots, not where the part is.

Pure: no clock, no I/O.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field

from geometry.se2 import Pose, wrap_angle


@dataclass
class HeadingBias:
    """The median heading offset between the sensed part and the robots' line after aligning pushes.

    Attributes:
        bound_rad: the sensing bound E_θ: a measurement beyond 2 E_θ is not a bias (a contact was lost, the
            part turned on its own) and is left out; the estimate never exceeds E_θ.
        min_pushes: measurements needed before the estimate is used (0: never used).
        samples: the kept measurements [rad], in push order.
        rejected: measurements left out as beyond 2 E_θ.
    """

    bound_rad: float
    min_pushes: int = 2
    samples: list[float] = field(default_factory=list)
    rejected: int = 0

    @property
    def estimate_rad(self) -> float:
        """The bias the robots are placed for: 0 until `min_pushes` measurements, then their median."""
        if self.min_pushes <= 0 or len(self.samples) < self.min_pushes:
            return 0.0
        median = statistics.median(self.samples)
        return max(-self.bound_rad, min(self.bound_rad, median))

    def placement(self, sensed: Pose) -> Pose:
        """The pose the robots are placed for: the sensed one turned back by the estimate."""
        return sensed[0], sensed[1], sensed[2] - self.estimate_rad

    def observe(self, placed_for: Pose, sensed_after: Pose) -> float | None:
        """Record one aligning push: the robots were placed for `placed_for`, the part was then sensed at
        `sensed_after`. Returns the measurement, or None when it was left out."""
        m = wrap_angle(sensed_after[2] - placed_for[2])
        if not math.isfinite(m) or abs(m) > 2.0 * self.bound_rad:
            self.rejected += 1
            return None
        self.samples.append(m)
        return m
