"""What `tandem run` shows while it runs: one live status line, and the cell's events counted, not listed.

The full event stream stays in the run's MCAP log; the terminal gets where the task stands (primitive k of the
plan, distance and heading to the goal, cell time, how fast the cell clock runs) and, at the end, how often
each kind of event happened and where.
"""

from __future__ import annotations

import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any, TextIO

from messages.control import Event
from messages.keys import CellKeys
from tandem.task.loop import Progress


def status_text(p: Progress, rate: float | None) -> str:
    """One status line, e.g. `primitive 3 (plan 23) x+ · goal 1.25 m, -4.0° · cell 120 s · 5.8x real time`.

    Args:
        p: the loop's report.
        rate: cell seconds per wall second since the first report (None before there is one to compare).
    """
    plan = f" (plan {p.planned})" if p.planned else ""
    doing = f"primitive {p.primitive}{plan} {p.name}" if p.name else f"done after {p.primitive} primitives"
    speed = f" · {rate:.1f}x real time" if rate is not None else ""
    return (
        f"{doing} · goal {p.distance_to_goal_m:.2f} m, {p.heading_to_goal_deg:+.1f}° · cell {p.cell_time_s:.0f} s"
        f"{speed}"
    )


class StatusLine:
    """Renders the task loop's progress: rewritten in place on a terminal, one line per report elsewhere."""

    def __init__(
        self, stream: TextIO | None = None, wall: Callable[[], float] = time.monotonic, enabled: bool = True
    ) -> None:
        """Write to `stream` (standard error by default) unless not `enabled`; `wall` times the cell clock."""
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.live = bool(getattr(self.stream, "isatty", lambda: False)())
        self.wall = wall
        self._first: tuple[float, float] | None = None  # (wall, cell) time of the first report [s]
        self._width = 0
        self._lock = threading.Lock()

    def __call__(self, progress: Progress) -> None:
        """Show `progress` (the `TaskLoop`'s callback)."""
        if not self.enabled:
            return
        now = self.wall()
        if self._first is None:
            self._first = (now, progress.cell_time_s)
        dt = now - self._first[0]
        rate = (progress.cell_time_s - self._first[1]) / dt if dt > 0.0 else None
        text = status_text(progress, rate)
        with self._lock:
            if self.live:
                self.stream.write("\r" + text.ljust(self._width))
                self._width = len(text)
            else:
                self.stream.write(text + "\n")
            self.stream.flush()

    def close(self) -> None:
        """End the live line, so what follows starts on a line of its own."""
        with self._lock:
            if self.live and self._width:
                self.stream.write("\n")
                self.stream.flush()
                self._width = 0


class EventTally:
    """Counts every event published in the cell, by kind and by the identity that published it (a tap of `tandem
    run`): the `events/<identity>` key it came on, which only that identity may publish on, not the payload's
    `source`, which is the publisher's own claim."""

    def __init__(self) -> None:
        self.kinds: Counter[str] = Counter()
        self.sources: dict[str, Counter[str]] = {}
        self._lock = threading.Lock()

    def attach(self, bus: Any, keys: CellKeys) -> None:
        """Subscribe to the cell's events (`bus` is a `tandem.bus.session.Bus`)."""
        bus.subscribe(keys.events, Event, lambda key, e: self.add(e, keys.writer_of(key)))

    def add(self, event: Event, identity: str) -> None:
        """Count one event `identity` published."""
        with self._lock:
            self.kinds[event.kind] += 1
            self.sources.setdefault(event.kind, Counter())[identity] += 1

    def close(self) -> None:
        """Nothing to release (the bus ends the subscription)."""

    def counts(self) -> dict[str, int]:
        """Events by kind, most frequent first."""
        with self._lock:
            return dict(self.kinds.most_common())

    def lines(self, limit: int = 6) -> list[str]:
        """A few summary lines: `speed_limit ×366 (r1 180, r2 186)`, most frequent first."""
        with self._lock:
            common = self.kinds.most_common()
            shown = [
                f"{kind} ×{n} ({', '.join(f'{s} {c}' for s, c in sorted(self.sources[kind].items()))})"
                for kind, n in common[:limit]
            ]
            rest = sum(n for _, n in common[limit:])
        out = []
        for k in range(0, len(shown), 3):
            out.append("events: " + "; ".join(shown[k : k + 3]) if k == 0 else "        " + "; ".join(shown[k : k + 3]))
        if rest:
            out.append(f"        and {rest} more of {len(common) - limit} other kinds (all in the log)")
        return out
