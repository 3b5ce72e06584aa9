"""Replays and duplicates: what a receiver already had from one source, refused by (session, sequence).

Tracker frames and schedules carry the session their publisher drew when it started (`new_session`) and a
number that grows within it. A receiver keeps, per source, the session it is following and the highest number
it took there: a message of that session numbered no higher is a duplicate or a replay; one of a session that
ended (the receiver followed a later one since) is a replay of an older run of the source. A new session is a
source that restarted, and is followed from its first message. Pure: no clock, no I/O.
"""

from __future__ import annotations

import secrets
from collections import Counter
from dataclasses import dataclass, field

SESSION_BITS = 62
"""A session is a random positive integer below 2**62 (exact in JSON, and in a float64-free decoder)."""


def new_session() -> int:
    """A fresh session number for a publisher that is starting (never 0, which is "before sessions")."""
    return 1 + secrets.randbelow((1 << SESSION_BITS) - 1)


@dataclass
class Freshness:
    """Per source: the session followed and the highest number taken in it, and the sessions left behind.

    Attributes:
        refused: messages refused, by reason (`duplicate`: a number already passed in the session followed;
            `old_session`: a session this receiver followed before and left).
    """

    session: int | None = None
    last_seq: int = -1
    left: set[int] = field(default_factory=set)
    refused: Counter[str] = field(default_factory=Counter)

    def accept(self, session: int, seq: int) -> bool:
        """Whether a message numbered `seq` of `session` is new (and, if so, take it as the newest).

        Returns:
            True for a message after every one taken from its session, or the first of a session never seen.
        """
        if session == self.session:
            if seq <= self.last_seq:
                self.refused["duplicate"] += 1
                return False
            self.last_seq = seq
            return True
        if session in self.left:
            self.refused["old_session"] += 1
            return False
        if self.session is not None:
            self.left.add(self.session)
        self.session, self.last_seq = session, seq
        return True

    @property
    def restarted(self) -> int:
        """Sessions left for a newer one (a source that restarted)."""
        return len(self.left)

    def total_refused(self) -> int:
        """Messages refused, for every reason."""
        return sum(self.refused.values())
