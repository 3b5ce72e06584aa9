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

    Kept per primitive: the part's own bias is common to all, but the robots' tracking offsets turn the line of
    each primitive's pair differently (r1 above r2 for one push, beside it for another). A primitive with fewer
    than `min_pushes` measurements of its own is placed for the median of all.

    Attributes:
        bound_rad: the sensing bound E_θ: a measurement beyond 2 E_θ is not a bias (a contact was lost, the
            part turned on its own) and is left out; an estimate never exceeds E_θ.
        min_pushes: measurements needed before an estimate is used (0: never used).
        samples: the kept measurements per primitive [rad], in push order.
        rejected: measurements left out as beyond 2 E_θ.
    """

    bound_rad: float
    min_pushes: int = 2
    samples: dict[str, list[float]] = field(default_factory=dict)
    rejected: int = 0

    @property
    def count(self) -> int:
        """Measurements kept, over every primitive."""
        return sum(len(v) for v in self.samples.values())

    def estimate_rad(self, primitive: str) -> float:
        """The bias `primitive`'s robots are placed for: its own median once it has `min_pushes` measurements,
        else the median of all once there are that many, else 0."""
        if self.min_pushes <= 0:
            return 0.0
        own = self.samples.get(primitive, [])
        pool = own if len(own) >= self.min_pushes else [m for v in self.samples.values() for m in v]
        if len(pool) < self.min_pushes:
            return 0.0
        return max(-self.bound_rad, min(self.bound_rad, statistics.median(pool)))

    def placement(self, primitive: str, sensed: Pose) -> Pose:
        """The pose `primitive`'s robots are placed for: the sensed one turned back by its estimate."""
        return sensed[0], sensed[1], sensed[2] - self.estimate_rad(primitive)

    def observe(self, primitive: str, placed_for: Pose, sensed_after: Pose) -> float | None:
        """Record one aligning push of `primitive`: its robots were placed for `placed_for`, the part was then
        sensed at `sensed_after`. Returns the measurement, or None when it was left out."""
        m = wrap_angle(sensed_after[2] - placed_for[2])
        if not math.isfinite(m) or abs(m) > 2.0 * self.bound_rad:
            self.rejected += 1
            return None
        self.samples.setdefault(primitive, []).append(m)
        return m
