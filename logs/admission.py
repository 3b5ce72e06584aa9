"""What the recorder keeps of each identity: the log stays bounded whatever one authenticated process sends.

A message is dropped, and counted by reason and by the identity of its key (`CellKeys.writer_of`), when:
- `size`: it is larger than its type's cap (`messages.limits`), which no honest message comes near;
- `rate`: its identity sent more than `bytes_per_s` (or `messages_per_s`) over its burst: a token bucket per
  identity, refilled on the monotonic clock. The limits are far above what a run at 20× sends (a robot's
  daemon then reports ~3 000 messages/s: commands, statuses, serial traffic);
- `channel_full`: its key already holds `channel_bytes` in this log;
- `log_full`: the log already holds `total_bytes`;
- `backlog`: the writer is `backlog` messages behind (a burst it cannot keep up with).
Pure: the clock is passed in.
"""

from __future__ import annotations

import threading
from collections import Counter
from dataclasses import dataclass

from messages.limits import TokenBucket, max_bytes

MIB = 1024 * 1024


@dataclass(frozen=True)
class RecorderLimits:
    """The bounds of one log (see the module docstring)."""

    bytes_per_s: float = 8 * MIB
    bytes_burst: float = 32 * MIB
    messages_per_s: float = 20_000.0
    messages_burst: float = 40_000.0
    channel_bytes: int = 512 * MIB
    total_bytes: int = 2048 * MIB
    backlog: int = 200_000


class Admission:
    """Decides, per message, whether the log keeps it; counts what it drops."""

    def __init__(self, limits: RecorderLimits | None = None) -> None:
        self.limits = limits or RecorderLimits()
        self.dropped: Counter[tuple[str, str]] = Counter()  # (reason, identity) → messages
        self.kept_bytes = 0
        self._channel_bytes: Counter[str] = Counter()
        self._buckets: dict[str, tuple[TokenBucket, TokenBucket]] = {}  # identity → (bytes, messages)
        self._lock = threading.Lock()  # messages arrive on several of Zenoh's threads

    def admit(self, key: str, identity: str, type_name: str, size: int, now_s: float, backlog: int) -> bool:
        """Whether to keep a message of `size` bytes of `type_name` on `key` from `identity` (else counted)."""
        lim = self.limits
        with self._lock:
            reason = ""
            if size > max_bytes(type_name):
                reason = "size"
            elif backlog >= lim.backlog:
                reason = "backlog"
            elif self.kept_bytes + size > lim.total_bytes:
                reason = "log_full"
            elif self._channel_bytes[key] + size > lim.channel_bytes:
                reason = "channel_full"
            else:
                buckets = self._buckets.get(identity)
                if buckets is None:
                    buckets = self._buckets[identity] = (
                        TokenBucket(lim.bytes_per_s, lim.bytes_burst, now_s),
                        TokenBucket(lim.messages_per_s, lim.messages_burst, now_s),
                    )
                in_bytes, in_messages = buckets
                # Both or neither: a message the byte budget refuses takes nothing from the message budget.
                if in_bytes.refill(now_s) < size or in_messages.refill(now_s) < 1.0:
                    reason = "rate"
                else:
                    in_bytes.take(now_s, size)
                    in_messages.take(now_s)
            if reason:
                self.dropped[(reason, identity)] += 1
                return False
            self.kept_bytes += size
            self._channel_bytes[key] += size
            return True

    def report(self) -> dict[str, dict[str, int]]:
        """What was dropped, by reason and identity (the summary's `dropped` shape)."""
        with self._lock:
            out: dict[str, dict[str, int]] = {}
            for (reason, identity), n in sorted(self.dropped.items()):
                out.setdefault(reason, {})[identity] = n
            return out
