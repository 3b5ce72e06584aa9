"""Progress bars for the slow parts of preparing a task (the rotation envelopes' Monte Carlo rollouts)."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager


@contextmanager
def envelope_progress(enabled: bool = True) -> Iterator[Callable[[str, int, int], None]]:
    """A tqdm bar on stderr (terminals only) fed with (primitive, done, total) steps."""
    from tqdm import tqdm

    bars: dict[str, tqdm] = {}

    def update(name: str, done: int, total: int) -> None:
        bar = bars.get(name)
        if bar is None:
            bar = bars[name] = tqdm(
                total=total,
                desc=f"{name} envelope",
                unit="step",
                leave=False,
                disable=None if enabled else True,
                file=sys.stderr,
            )
        bar.total = total
        bar.update(done - bar.n)

    try:
        yield update
    finally:
        for bar in bars.values():
            bar.close()
