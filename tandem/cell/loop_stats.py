"""The control loop's own timing: how long a daemon takes from a tracker frame to its command on the wire.

A fixed histogram rather than a list of samples: a daemon runs for hours, and a growing list both leaks and
costs the garbage collector passes that themselves show as latency. Percentiles are read as the upper edge of
their bin (never optimistic by more than one bin, `BIN_NS`); the maximum is exact.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict

import numpy as np

from messages.runtime import BaseStatus, loop_figures

BIN_NS = 50_000
BINS = 2000  # 0–100 ms in 50 µs bins; longer ones land in the last bin (the exact maximum is kept apart)


class LoopStats:
    """Durations of control ticks [ns], with the count of those longer than a control period."""

    def __init__(self, period_ns: int) -> None:
        if period_ns <= 0:
            msg = f"control period must be positive, got {period_ns} ns"
            raise ValueError(msg)
        self.period_ns = period_ns
        self._counts = np.zeros(BINS, dtype=np.int64)
        self.ticks = 0
        self.late = 0
        self.max_ns = 0

    def add(self, duration_ns: int) -> None:
        """One tick took `duration_ns` (a negative one, from a clock step, counts as zero)."""
        d = max(0, duration_ns)
        self._counts[min(d // BIN_NS, BINS - 1)] += 1
        self.ticks += 1
        self.max_ns = max(self.max_ns, d)
        if d > self.period_ns:
            self.late += 1

    def percentile_ms(self, q: float) -> float:
        """The `q`-th percentile (0–100) [ms]; 0 before the first tick."""
        if not 0.0 <= q <= 100.0:
            msg = f"percentile must be within [0, 100], got {q}"
            raise ValueError(msg)
        if self.ticks == 0:
            return 0.0
        rank = max(1, int(np.ceil(q / 100.0 * self.ticks)))
        k = int(np.searchsorted(np.cumsum(self._counts), rank))
        upper = self.max_ns if k >= BINS - 1 else (k + 1) * BIN_NS  # the overflow bin reaches the maximum
        return min(upper, self.max_ns) / 1e6


def loop_report(statuses: Mapping[str, BaseStatus], period_ms: float) -> dict[str, dict[str, float]]:
    """Each robot's loop timing from its last status, for a run's summary (`late`: ticks over `period_ms`)."""
    return {rid: {"period_ms": period_ms, **loop_figures(asdict(s))} for rid, s in sorted(statuses.items())}


def loop_line(robot: str, loop: Mapping[str, float], source: str) -> str:
    """One robot's loop figures as a line of a command's human-readable output (`source`: where they come from)."""
    period = f"the {loop['period_ms']:.0f} ms control period" if "period_ms" in loop else "a control period"
    return (
        f"  {robot} control loop ({source}): p50 {loop['p50_ms']:.2f} ms, p99 {loop['p99_ms']:.2f} ms, max "
        f"{loop['max_ms']:.1f} ms; {loop['late']:.0f} of {loop['ticks']:.0f} ticks over {period}"
    )
