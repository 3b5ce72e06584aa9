"""`tandem check`: the cell's processes started as for a run, watched before anything moves.

This process hosts the router (the run's security: per-run passwords, the cell's certificates or an open bus)
and stands in for the coordinator: it serves the scenario digest and declares the coordinator's liveliness token,
so the daemons wake their bases and confirm the scenario as they would for a task, but it sends no schedule.
Then, in order:

1. it waits (wall clock, `start_timeout_s`) until every robot's daemon has confirmed the digest or refused it;
2. it watches `window_s` of cell time: tracker frames (arrival, stamp, sequence, the source's latency report,
   the bodies), every daemon's status;
3. it probes every daemon host's wall clock (`ClockProbe`/`ClockEcho`, the NTP estimate);
4. it presses the operator's e-stop and times each base's stopped status (skipped when a daemon runs on its
   robot: the stop is latched and would outlast the check);
5. it stops the children (daemons first) and judges what it saw (`tandem.run.preflight_checks`).
"""

from __future__ import annotations

import functools
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from geometry.units import NS
from messages.control import Event
from messages.keys import OPERATOR, CellKeys
from messages.runtime import BaseState, BaseStatus, ClockEcho, ClockProbe, EStop
from messages.scenario import Scenario
from messages.stop_reason import StopReason
from messages.tracker import TrackerFrame
from tandem.bus.certificates import certificate_validity
from tandem.bus.session import Bus
from tandem.run.host import Backend, BusPlan, standing_in_for_the_coordinator
from tandem.run.preflight_checks import (
    CheckLimits,
    CheckResult,
    ClockSample,
    EStopSeen,
    Observations,
    SeenFrame,
    evaluate,
)


@dataclass(frozen=True)
class PreflightSettings:
    """How long the preflight watches and waits.

    Attributes:
        window_s: cell time of tracking watched [s].
        start_timeout_s: wall time every daemon has to answer the scenario digest [s] (a cold start imports for
            seconds; a loaded host takes longer).
        probes: clock probes per daemon.
        probe_period_s: wall time between probes [s].
        estop_wait_s: how long to wait for the bases' stopped statuses [s] (more than the limit, so a late one is
            measured rather than missed).
        estop_on_board: press the e-stop even when a robot's daemon runs on board (it then stays stopped until
            restarted).
        limits: what the checks accept.
    """

    window_s: float = 2.0
    start_timeout_s: float = 60.0
    probes: int = 10
    probe_period_s: float = 0.05
    estop_wait_s: float = 2.0
    estop_on_board: bool = False
    limits: CheckLimits = field(default_factory=CheckLimits)


class CellWatcher:
    """Everything the preflight hears on the cell's keys, collected under a lock from Zenoh's threads."""

    def __init__(self, bus: Bus, keys: CellKeys, robots: Sequence[str], clock: Callable[[], int] = time.monotonic_ns):
        self.bus, self.keys, self.robots, self.clock = bus, keys, tuple(robots), clock
        self._lock = threading.Condition()
        self.frames: list[SeenFrame] = []
        self.statuses: dict[str, list[tuple[int, BaseStatus]]] = {r: [] for r in self.robots}
        self.digests: dict[str, str] = {}
        self.echoes: dict[str, list[ClockSample]] = {r: [] for r in self.robots}
        self._sent: dict[int, int] = {}
        self.watching = False

    def attach(self) -> None:
        """Subscribe to frames, statuses, tokens, events and clock echoes."""
        k = self.keys
        self.bus.subscribe(k.tracker_frame, TrackerFrame, lambda _k, f: self._on_frame(f))
        for rid in self.robots:
            self.bus.subscribe(k.robot(rid, "status"), BaseStatus, functools.partial(self._on_status, rid))
            self.bus.subscribe(k.robot(rid, "clock"), ClockEcho, functools.partial(self._on_echo, rid))
            self.bus.watch_liveliness(k.robot(rid, "alive"), functools.partial(self._on_token, rid))
            self.bus.subscribe(k.events_from(rid), Event, functools.partial(self._on_event, rid))

    def _on_frame(self, frame: TrackerFrame) -> None:
        now = self.clock()
        with self._lock:
            if self.watching:
                bodies = {b.name: (b.x_m, b.y_m, b.theta_rad) for b in frame.bodies}
                self.frames.append(SeenFrame(now, frame.t_ns, frame.seq, frame.latency_ns, bodies))
                self._lock.notify_all()

    def _on_status(self, robot: str, _key: str, status: BaseStatus) -> None:
        now = self.clock()
        with self._lock:
            self.statuses[robot].append((now, status))
            if status.reason.startswith(StopReason.SCENARIO_MISMATCH.value):
                self.digests[robot] = status.reason
            self._lock.notify_all()

    def _on_event(self, robot: str, _key: str, event: Event) -> None:
        if event.kind == "scenario_mismatch":
            with self._lock:
                self.digests[robot] = event.detail
                self._lock.notify_all()

    def _on_token(self, robot: str, _key: str, alive: bool) -> None:
        if alive:
            with self._lock:
                self.digests.setdefault(robot, "")
                self._lock.notify_all()

    def _on_echo(self, robot: str, _key: str, echo: ClockEcho) -> None:
        received = time.time_ns()
        with self._lock:
            if echo.robot == robot and self._sent.get(echo.seq) == echo.sent_ns:
                self.echoes[robot].append(ClockSample(echo.sent_ns, received, echo.host_ns))

    def wait(self, ready: Callable[[], bool], timeout_s: float) -> bool:
        """Wait until `ready()` (checked under the lock at every message) or `timeout_s` of wall time."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while not ready():
                left = deadline - time.monotonic()
                if left <= 0.0:
                    return False
                self._lock.wait(min(left, 0.1))
            return True

    def answered(self, exited: Callable[[str], int | None]) -> bool:
        """Every robot's daemon confirmed or refused the scenario, or exited (`exited`: a child's exit status, None
        while it runs or when it is not this process's); call under `wait`."""
        for rid in self.robots:
            code = exited(rid)
            if rid not in self.digests and code is not None:
                self.digests[rid] = f"its daemon exited with status {code} before answering"
        return all(r in self.digests for r in self.robots)

    def watched_s(self) -> float:
        """Cell time covered by the frames watched so far [s]."""
        return (self.frames[-1].t_ns - self.frames[0].t_ns) / NS if len(self.frames) > 1 else 0.0

    def probe(self, seq: int) -> None:
        """Ask every daemon for its host's clock."""
        sent = time.time_ns()
        with self._lock:
            self._sent[seq] = sent
        self.bus.publish(self.keys.clock_probe, ClockProbe(seq, sent))

    def set_watching(self, on: bool) -> None:
        """Keep the frames that arrive from now on (True) or no more (False)."""
        with self._lock:
            self.watching = on

    def fill(self, seen: Observations) -> None:
        """Copy what was heard into `seen`: frames, statuses, digests, clock probes."""
        with self._lock:
            seen.frames = list(self.frames)
            seen.statuses = {r: [s for _t, s in v] for r, v in self.statuses.items()}
            seen.digests = dict(self.digests)
            seen.clocks = {r: list(v) for r, v in self.echoes.items()}

    def statuses_since(self, robot: str, since_ns: int) -> list[tuple[int, BaseStatus]]:
        """`robot`'s statuses that arrived after `since_ns` [ns; `clock`]."""
        with self._lock:
            return [(t, s) for t, s in self.statuses[robot] if t > since_ns]


def _estop_test(watcher: CellWatcher, robots: Sequence[str], wait_s: float) -> dict[str, EStopSeen]:
    """Press the operator's e-stop; per robot, how long until its stopped status came."""
    pressed = watcher.clock()
    keys = watcher.keys
    watcher.bus.publish(keys.estop_from(OPERATOR), EStop(0, OPERATOR, "tandem check: e-stop test"))

    def stopped(robot: str) -> tuple[int, BaseStatus] | None:
        for t, s in watcher.statuses_since(robot, pressed):
            if s.state is BaseState.STOPPED and s.reason.startswith(StopReason.ESTOP.value):
                return t, s
        return None

    watcher.wait(lambda: all(stopped(r) is not None for r in robots), wait_s)
    out = {}
    for rid in robots:
        hit = stopped(rid)
        out[rid] = EStopSeen(True) if hit is None else EStopSeen(True, (hit[0] - pressed) / NS, hit[1].reason)
    return out


def check_cell(
    scenario: Scenario,
    keys: CellKeys,
    plan: BusPlan,
    backend: Backend,
    settings: PreflightSettings,
    keys_dir: Path | None = None,
    on_board: Sequence[str] = (),
    progress: Callable[[int, int], None] | None = None,
) -> list[CheckResult]:
    """Start the cell's processes, watch them, press the e-stop, stop them, and judge (the module docstring).

    Args:
        scenario: the resolved scenario.
        keys: the cell's keys.
        plan: the router's endpoints and security (as for a run).
        backend: the cell's processes (simulated or hardware).
        settings: windows, timeouts and limits.
        keys_dir: the cell's certificates (judged for validity), if the bus uses them.
        on_board: robots whose daemons run on their robots (not started here).
        progress: called with (steps done, steps in all) as it goes: started, answered, watched, probed, e-stopped.
    """
    steps = 5

    def step(done: int) -> None:
        if progress is not None:
            progress(done, steps)

    robots = scenario.robot_ids
    seen = Observations(window_s=settings.window_s)
    with standing_in_for_the_coordinator(scenario, keys, plan) as (bus, connect, children):
        watcher = CellWatcher(bus, keys, robots)
        watcher.attach()
        backend.start(children, connect)
        step(1)

        def exited(name: str) -> int | None:
            proc = children.processes.get(name)
            return None if proc is None else proc.poll()

        # A daemon that exits (a port that does not open, a scenario it refuses) answers nothing: stop waiting.
        watcher.wait(lambda: watcher.answered(exited), settings.start_timeout_s)
        step(2)
        watcher.set_watching(True)
        # Cell time, not wall: a slowed simulated cell is watched as long as a real one; wall bounds it. A
        # tracker bridge that exited sends nothing more.
        watcher.wait(
            lambda: watcher.watched_s() >= settings.window_s or exited("tracker") is not None,
            5.0 * settings.window_s + 5.0,
        )
        step(3)
        for seq in range(settings.probes):
            watcher.probe(seq)
            time.sleep(settings.probe_period_s)
        time.sleep(0.2)  # the last echoes
        watcher.set_watching(False)
        step(4)
        if on_board and not settings.estop_on_board:
            seen.estops = {r: EStopSeen(False) for r in robots}
        else:
            seen.estops = _estop_test(watcher, robots, settings.estop_wait_s)
        step(5)
    watcher.fill(seen)
    if keys_dir is not None:
        seen.credentials = "certificates"
        seen.certificates = certificate_validity(keys_dir)
    elif plan.credentials is None:
        seen.credentials = "open"
    return evaluate(scenario, seen, settings.limits)
