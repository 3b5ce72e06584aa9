"""One configuration everywhere, on the bus: the coordinator serves its scenario digest, the others check theirs.

`serve_scenario_digest` publishes a `ScenarioDigest` on `tandem/<cell>/scenario` at once and then every second
(for processes that started before the coordinator and wait on the key), and answers queries on the key (for
processes that start after it: they ask once and have the answer within milliseconds). `watch_scenario_digest`
is the other side: subscribe and ask. `DigestCheck` compares what arrives with this process's own digest;
a robot daemon drives nothing before it matches, and a mismatch is final.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from enum import StrEnum

from messages.keys import CellKeys
from messages.scenario import Scenario
from messages.scenario_digest import ScenarioDigest, mismatch_reason, scenario_digest
from tandem.bus.session import Bus

_log = logging.getLogger(__name__)

PERIOD_S = 1.0
"""The digest is re-published this often [s]."""


class DigestServer:
    """Publishes one scenario's digest periodically and answers queries for it, until `stop()`.

    Attributes:
        message: the digest message served (its `t_ns` is restamped on every publication).
    """

    def __init__(
        self,
        bus: Bus,
        keys: CellKeys,
        scenario: Scenario,
        source: str = "coordinator",
        period_s: float = PERIOD_S,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        """Prepare to serve `scenario`'s digest on `keys.scenario`; nothing is sent before `start()`.

        Args:
            bus: the session to publish and answer on.
            keys: the cell's keys.
            scenario: the resolved scenario of the cell.
            source: who serves it, as mismatch messages name it.
            period_s: re-publication period [s].
            clock_ns: stamps the messages [ns].

        Raises:
            ValueError: `period_s` is not > 0.
        """
        if not period_s > 0.0:
            msg = f"digest period must be > 0 s, got {period_s}"
            raise ValueError(msg)
        self.bus = bus
        self.key = keys.scenario
        self.period_s = period_s
        self._clock_ns = clock_ns
        self.message = ScenarioDigest(0, source, scenario.name, scenario_digest(scenario))
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def current(self) -> ScenarioDigest:
        """The digest message, stamped now."""
        m = self.message
        return ScenarioDigest(self._clock_ns(), m.source, m.scenario_name, m.digest)

    def start(self) -> None:
        """Answer queries, publish now, then every `period_s` from a thread."""
        self.bus.serve(self.key, self.current)
        self._thread = threading.Thread(target=self._run, name="scenario-digest", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """End the periodic publication (the queryable ends with the bus session)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        while not self.bus.closed:
            try:
                self.bus.publish(self.key, self.current())
            except Exception:  # a publication that fails once must not end the service
                _log.exception("publishing the scenario digest on %s failed", self.key)
            if self._stop.wait(self.period_s):
                return


def serve_scenario_digest(
    bus: Bus, keys: CellKeys, scenario: Scenario, source: str = "coordinator", period_s: float = PERIOD_S
) -> DigestServer:
    """Serve `scenario`'s digest on `tandem/<cell>/scenario` (published every `period_s` and on query).

    Args:
        bus: the session to publish and answer on (the coordinator's).
        keys: the cell's keys.
        scenario: the resolved scenario of the cell.
        source: who serves it, as mismatch messages name it.
        period_s: re-publication period [s].

    Returns:
        The running server; `stop()` ends the publication (closing the bus ends both).
    """
    server = DigestServer(bus, keys, scenario, source, period_s)
    server.start()
    return server


def watch_scenario_digest(bus: Bus, keys: CellKeys, on_digest: Callable[[ScenarioDigest], None]) -> None:
    """Call `on_digest` with every digest published on the cell's key, and with the answer to one query now.

    Both arrive on Zenoh threads; `on_digest` must be thread-safe (`DigestCheck.offer` is).
    """
    bus.subscribe(keys.scenario, ScenarioDigest, lambda _k, m: on_digest(m))
    bus.query(keys.scenario, ScenarioDigest, lambda _k, m: on_digest(m))


class DigestState(StrEnum):
    """Where a process stands with the cell's scenario."""

    PENDING = "pending"  # no digest received yet
    CONFIRMED = "confirmed"  # the cell's digest equals ours
    MISMATCH = "mismatch"  # it differs (final: a process never moves on another cell's scenario)


class DigestCheck:
    """This process's scenario digest against the cell's; thread-safe.

    Attributes:
        scenario_name: this process's scenario name.
        digest: this process's scenario digest.
        who: this process, as mismatch messages name it (`daemon r1`, `sim cell`).
        mismatch: the mismatch message ("" unless the state is MISMATCH).
    """

    def __init__(self, scenario: Scenario, who: str) -> None:
        """Check against `scenario`'s digest; `who` names this process in the mismatch message."""
        self.scenario_name = scenario.name
        self.digest = scenario_digest(scenario)
        self.who = who
        self.mismatch = ""
        self._state = DigestState.PENDING
        self._cond = threading.Condition()

    @property
    def state(self) -> DigestState:
        """The state now."""
        with self._cond:
            return self._state

    def offer(self, received: ScenarioDigest) -> DigestState | None:
        """Compare a received digest with ours.

        Returns:
            The new state when this message changed it (CONFIRMED the first time it matches, MISMATCH the first
            time it differs), None otherwise (a repeat, or anything after a mismatch).
        """
        with self._cond:
            if self._state is DigestState.MISMATCH:
                return None
            if received.digest == self.digest:
                if self._state is DigestState.CONFIRMED:
                    return None
                self._state = DigestState.CONFIRMED
            else:
                self._state = DigestState.MISMATCH
                self.mismatch = mismatch_reason(received, self.scenario_name, self.digest, self.who)
            self._cond.notify_all()
            return self._state

    def wait(self, timeout_s: float) -> DigestState:
        """Block until a digest decided the state, or `timeout_s` passed [s]; returns the state then."""
        with self._cond:
            self._cond.wait_for(lambda: self._state is not DigestState.PENDING, timeout=timeout_s)
            return self._state
