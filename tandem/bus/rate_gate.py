"""A subscriber's rate limit per key (each key has one writer identity): a token bucket per key, checked before
a payload is decoded, so a flood of valid messages from one identity costs a subscriber a counter each."""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Callable

from messages.limits import TokenBucket

MAX_KEYS = 1024
"""Buckets kept; further keys (possible only on an open bus) share one."""


class RateGate:
    """Admits at most `rate` messages a second per key after a burst of `burst` (see the module docstring)."""

    def __init__(self, rate: float, burst: float, clock_s: Callable[[], float]) -> None:
        self.rate, self.burst, self.clock_s = rate, burst, clock_s
        self.limited: Counter[str] = Counter()  # messages refused, by key
        self._buckets: dict[str, TokenBucket] = {}
        self._lock = threading.Lock()

    def take(self, key: str) -> bool:
        """Whether a message on `key` is admitted now (else counted under `key`)."""
        now = self.clock_s()
        with self._lock:
            bucket = self._buckets.get(key)
            if bucket is None:
                slot = key if len(self._buckets) < MAX_KEYS else "*"
                bucket = self._buckets.setdefault(slot, TokenBucket(self.rate, self.burst, now))
            if bucket.take(now):
                return True
            self.limited[key] += 1
            return False
