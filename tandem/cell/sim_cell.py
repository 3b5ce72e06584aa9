"""The simulated cell on the bus: the world, its overhead tracker and one emulated Create 2 per robot.

The world advances on the sim clock, paced against the monotonic clock at `speed` × real time. Each base is a
`Create2Emulator` on its own pseudo-terminal: the robot daemons' real serial drivers talk to it byte for byte,
and the wheel speeds it receives drive the simulated base. The tracker publishes frames on the same key as a
real tracker bridge, stamped with the sim clock (the cell clock every process follows).
"""

from __future__ import annotations

import functools
import logging
import math
import sys
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass

import numpy as np

from geometry.part import PartGeometry
from geometry.units import NS
from messages.keys import SIM, CellKeys
from messages.runtime import ContactForces
from messages.scenario import Scenario
from messages.tracker import TrackerFrame
from planner.workspace import ClearanceWatch, Footprint, WorkspaceChecker
from sim_backend.create2_emulator import Create2Emulator
from sim_backend.tracker import SimTracker
from sim_backend.world import SimWorld
from tandem.bus.session import Bus
from tandem.compute.warm_cache import load_world_kernels
from tandem.task.model import park_robots

_log = logging.getLogger(__name__)

# The GIL switch interval of a process that hosts the sim cell [s] (see `SimHost.start`).
SWITCH_INTERVAL_S = 0.0002


@dataclass(frozen=True)
class SimTruth:
    """What only the simulation knows, for the run's summary.

    Attributes:
        t_ns: sim time [ns].
        part: true part pose (x [m], y [m], θ [rad]).
        obstacle_contact: the part or a robot touched an obstacle or a wall at some point.
    """

    t_ns: int
    part: tuple[float, float, float]
    obstacle_contact: bool


class SimHost:
    """World + tracker + emulated bases, stepped on a paced sim clock in a thread."""

    def __init__(self, scenario: Scenario, seed: int, bus: Bus, keys: CellKeys, speed: float = 1.0) -> None:
        if scenario.task is None or scenario.workspace is None:
            msg = f"scenario {scenario.name!r} has no task or workspace to simulate"
            raise ValueError(msg)
        if not (math.isfinite(speed) and speed > 0.0):
            msg = f"--speed must be a positive number, got {speed!r}"
            raise ValueError(msg)
        self.scenario = scenario
        self.bus = bus
        self.keys = keys
        self.speed = speed
        part = PartGeometry.from_spec(scenario.part)
        self.checker = WorkspaceChecker(scenario.workspace)
        self._bare = Footprint(part.vertices, part.circumradius_m)
        self._watch = ClearanceWatch(self.checker, self._bare, scenario.robot.radius_m)
        world_rng, tracker_rng, park_rng = (
            np.random.default_rng(s) for s in np.random.SeedSequence([seed, 0, 7]).spawn(3)
        )
        start = scenario.task.start
        robots = park_robots(scenario, part, start, self.checker, park_rng)
        self.world = SimWorld(scenario, part, world_rng, start, robots)
        self.tracker = SimTracker(scenario.tracker, scenario.errors, scenario.bodies, tracker_rng)
        ctl = scenario.control
        self.substeps = max(1, round(scenario.tracker.rate_hz / ctl.rate_hz))
        self.dt_sub = 1.0 / (ctl.rate_hz * self.substeps)
        self._lock = threading.Lock()
        self._travel = [[0.0, 0.0], [0.0, 0.0]]
        self.emulators = [
            Create2Emulator(on_wheels=functools.partial(self._command, j), wheel_travel=functools.partial(self._odo, j))
            for j in range(2)
        ]
        # Load the contact kernels now, not at the first contact: numba's cached code took 0.3-0.8 s of wall to
        # load on its first call, the world fell that far behind its clock in the first push (always at the
        # same sim time, t = 38.84 s of the assembly task) and caught up in a burst of periods the daemons could
        # not answer in time, and at --speed 20 the first push failed. Loading them (0.07 s once loaded) runs a
        # world of its own with its own generators, so this one is unchanged.
        load_world_kernels(scenario)
        self._pending: deque[tuple[int, TrackerFrame]] = deque()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.touched = False
        self.contact = ""
        self.overruns = 0
        self.drives_per_period: list[Counter[int]] = [Counter(), Counter()]
        # False silences the tracker while the world goes on: what a tracker failure looks like.
        self.tracker_enabled = True

    @property
    def ports(self) -> dict[str, str]:
        """Serial device of each robot's emulated base."""
        return {rid: emu.port for rid, emu in zip(self.scenario.robot_ids, self.emulators, strict=True)}

    def _odo(self, j: int) -> tuple[float, float]:
        with self._lock:
            return self._travel[j][0], self._travel[j][1]

    def _command(self, j: int, left: float, right: float) -> None:
        with self._lock:
            self.world.command(j, left, right)

    def start(self) -> None:
        """Start stepping the world."""
        # The emulators' threads hand the daemons' wheel commands to the world; with CPython's default 5 ms GIL
        # switch interval one may wait up to 5 ms of wall (100 ms of sim time at --speed 20) behind the stepping
        # thread. A shorter interval bounds that wait in this process. (It did not by itself remove the bursts of
        # late commands seen at --speed 20: their main cause was the kernel load that `__init__` now does first.)
        sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL_S))
        self._thread = threading.Thread(target=self._run, name="sim-world", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop the world and close the emulated ports."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for emu in self.emulators:
            emu.close()
        for rid, tally in zip(self.scenario.robot_ids, self.drives_per_period, strict=True):
            _log.info("%s: control periods by drive commands received in them: %s", rid, dict(sorted(tally.items())))

    def truth(self) -> SimTruth:
        """The true state now."""
        with self._lock:
            return SimTruth(self.world.t_ns, self.world.part_pose, self.touched)

    def _run(self) -> None:
        wall0 = time.monotonic()
        latency = round(self.scenario.tracker.latency_s * NS)
        lagging = False
        seen = [0, 0]
        while not self._stop.is_set():
            with self._lock:
                w = self.world
                for j, emu in enumerate(self.emulators):
                    # Drive Directs that came in during the last period: 1 when each tick's command reached the
                    # world in time, 0 then 2 when one missed the period it was meant for (latency × speed).
                    drives = emu.drives
                    self.drives_per_period[j][drives - seen[j]] += 1
                    seen[j] = drives
                w.solve(self.dt_sub * self.substeps)
                stalls = list(w.events)
                w.events.clear()
                frames = []
                for _ in range(self.substeps):
                    w.advance(self.dt_sub)
                    for j, rb in enumerate(w.robots):
                        self._travel[j][0] += rb.left_m_s * self.dt_sub
                        self._travel[j][1] += rb.right_m_s * self.dt_sub
                    self._pending.append((w.t_ns + latency, self.tracker.capture(w.t_ns, w.truth())))
                    while self._pending and self._pending[0][0] <= w.t_ns:
                        frames.append(self._pending.popleft()[1])
                if not self.touched:
                    centres = [(rb.x_m, rb.y_m) for rb in w.robots]
                    part_ok, robots_ok = self._watch.check(w.part_pose, centres)
                    self.touched = not (part_ok and all(robots_ok))
                    if self.touched:
                        who = ["part"] if not part_ok else []
                        who += [rid for rid, ok in zip(self.scenario.robot_ids, robots_ok, strict=True) if not ok]
                        where = {
                            "part": w.part_pose,
                            **{rid: tuple(c) for rid, c in zip(self.scenario.robot_ids, centres, strict=True)},
                        }
                        self.contact = f"{', '.join(who)} at t = {w.t_s:.2f} s: " + "; ".join(
                            f"{b} ({', '.join(f'{v:.3f}' for v in where[b][:2])})" for b in who
                        )
                        _log.warning("obstacle contact: %s", self.contact)
                t_s = w.t_s
                forces = ContactForces(w.t_ns, w.contact_normals(), w.contact_tangentials())
            # The period's frames go out at once, then the next period waits for its time on the paced clock. The
            # world takes wheel commands only between periods, so a daemon has the whole period (2 ms of wall at
            # --speed 20) to answer whichever frame it ticks on; spreading the frames over the period, as a real
            # tracker would, left the answer to the period's last frames a fraction of that. It also cost a sleep
            # per frame (100 a sim second). Only the wall instant a frame leaves changes, not its content or stamp.
            if self.tracker_enabled:
                for frame in frames:
                    self.bus.publish(self.keys.tracker_frame, frame)
            self.bus.publish(self.keys.sim_contacts, forces)
            for event in stalls:
                _log.warning("%s: %s", event.source, event.detail)
                self.bus.publish(self.keys.events_from(SIM), event)
            lag = time.monotonic() - (wall0 + t_s / self.speed)
            if lag > 0.1:
                self.overruns += 1
                if not lagging:  # once per episode: when and how far, not one line per control period
                    _log.warning("world %.2f s behind its paced clock at t = %.2f s", lag, t_s)
            lagging = lag > 0.1
            if lag < 0.0 and self._stop.wait(-lag):
                return
