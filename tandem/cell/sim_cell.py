"""The simulated cell on the bus: the world, its overhead tracker and one emulated Create 2 per robot.

The world advances on the sim clock one control period at a time. Each base is a `Create2Emulator` on its own
pseudo-terminal: the robot daemons' real serial drivers talk to it byte for byte, and the wheel speeds it
receives drive the simulated base. The tracker publishes frames on the same key as a real tracker bridge,
stamped with the sim clock (the cell clock every process follows).

The simulated cell never runs ahead of the control it simulates, so a run's outcome does not depend on how busy
its host is (issue 22 §3):
- a period starts only once each robot's command for it (the daemon's tick on the previous period's last frame)
  has reached its emulated base, or after `COMMAND_WAIT_S` of wall time (counted: `command_waits`; a robot whose
  commands stop coming, a dead daemon or an unplugged port, is waited for no more until they resume);
- in a `tandem run` the coordinator holds the clock (`held`): it grants cell time up to the end of each of its
  waits (`tandem.cell.sim_clock`), so deciding costs no cell time, as in the lockstep trials, and its sensing
  windows and schedule start times fall on the same periods however long the deciding took;
- the world is paced at `speed` × real time; when the host cannot keep that pace (more than `SLOWDOWN_S` behind)
  the pace is re-anchored instead of caught up in a burst: the sim clock slows down, one log line per episode,
  counted in `slowdowns`, and the summary's `sim_speed` is the speed it kept.
The physics and the control are those of a period whatever the wall clock did: the same commands in the same
periods, the same frames.

On a ROS 2 graph instead (`ros2`, `tandem sim-cell --ros2`), each base is a simulated `diff_drive_controller`
(`sim_backend.ros2_diff_drive`, taking `cmd_vel`, publishing `odom` stamped with the sim clock) and the tracker
a simulated mocap driver (`sim_backend.ros2_mocap`, one `PoseStamped` per body, stamped with its capture time):
what a `tandem run --backend hardware` with the `ros2` protocol and a ROS 2 tracker drives in a ROS 2 lab. The
world waits for their commands as for the emulators' Drive Directs.
"""

from __future__ import annotations

import functools
import logging
import math
import sys
import threading
import time
from collections import Counter, deque
from dataclasses import asdict, dataclass, replace
from typing import Protocol

from geometry.part import PartGeometry
from geometry.units import NS
from messages.control import Event
from messages.freshness import new_session
from messages.keys import SIM, CellKeys
from messages.runtime import ContactForces
from messages.scenario import Scenario
from messages.tracker import TrackerFrame
from planner.workspace import ClearanceWatch, Footprint, WorkspaceChecker
from sim_backend.cell import simulated_cell
from sim_backend.cell_errors import run_generators
from sim_backend.create2_emulator import Create2Emulator
from sim_backend.ros2_diff_drive import SimDiffDrive
from sim_backend.ros2_mocap import SimMocap
from tandem.bus.session import Bus
from tandem.cell.sim_clock import CLOCK_KIND, period_ns
from tandem.compute.warm_cache import load_world_kernels
from tandem.task.model import park_robots

_log = logging.getLogger(__name__)

# The GIL switch interval of a process that hosts the sim cell [s] (see `SimHost.start`).
SWITCH_INTERVAL_S = 0.0002

COMMAND_WAIT_S = 0.5
"""Longest wall wait for a robot's command before a period starts without it [s] (a daemon descheduled for
140 ms on a loaded 2-core host answers well within it; a dead one is not waited for after `GIVE_UP_WAITS`)."""

GIVE_UP_WAITS = 2
"""Consecutive periods without a robot's command after which the world stops waiting for it (until it answers)."""

SLOWDOWN_S = 0.1
"""The world this far behind its paced clock re-anchors the pace: the sim clock slows down [s of wall]."""

EPISODE_END_S = 1.0
"""A slowdown ends when the world kept its pace this long [s of wall] (one log line at each end)."""


class SimBase(Protocol):
    """What the world needs of a simulated base: its commands counted, to wait on (a Create 2 emulator, a
    simulated ROS 2 controller)."""

    @property
    def drives(self) -> int:
        """Drive commands received in all."""
        ...

    @property
    def port(self) -> str:
        """Where its daemon reaches it."""
        ...

    def wait_for_drives(self, count: int, timeout_s: float) -> bool:
        """Wait until `count` drive commands were received in all (each handed to the world)."""
        ...

    def switch_off(self) -> None:
        """Answer nothing from now on."""
        ...

    def close(self) -> None:
        """Release its port or session."""
        ...


@dataclass(frozen=True)
class Ros2Graph:
    """The ROS 2 graph a simulated cell's robots and mocap join (`SimHost`'s `ros2`).

    Attributes:
        connect: the graph's Zenoh router (rmw_zenohd's, or zenoh-bridge-ros2dds's).
        dialect: `rmw_zenoh` or `bridge` (zenoh-bridge-ros2dds's keys).
        domain: the ROS domain id.
    """

    connect: str
    dialect: str = "rmw_zenoh"
    domain: int = 0

    def pose_topic(self, body: str) -> str:
        """The simulated mocap's topic of `body` (vrpn_mocap's naming)."""
        return f"/vrpn_mocap/{body}/pose"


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


@dataclass(frozen=True)
class ClockReport:
    """How the simulated cell's clock kept its pace, for the run's summary.

    Attributes:
        overruns: periods that started more than `SLOWDOWN_S` behind the paced clock (each re-anchored the pace).
        slowdowns: episodes of such periods (the sim clock slowed down; one log line each).
        command_waits: periods that started without a robot's command after `COMMAND_WAIT_S`.
        speed: sim time over wall time while the world was free to run (not held by the coordinator).
        held_s: wall time the world waited for the coordinator's grant [s].
    """

    overruns: int
    slowdowns: int
    command_waits: int
    speed: float
    held_s: float


class SimHost:
    """World + tracker + emulated bases, stepped on a paced sim clock in a thread."""

    def __init__(
        self,
        scenario: Scenario,
        seed: int,
        bus: Bus | None,
        keys: CellKeys,
        speed: float = 1.0,
        *,
        held: bool = False,
        run: int = 0,
        hidden: frozenset[str] = frozenset(),
        switched_off: frozenset[str] = frozenset(),
        ros2: Ros2Graph | None = None,
    ) -> None:
        """A cell for `scenario`'s task (world seeded by `seed`), not stepping before `start()`.

        Args:
            scenario: the resolved scenario (with a task and a workspace).
            seed: seed of the world, the tracker's noise and the robots' parking.
            bus: the session frames and contact forces go out on (None with `ros2`: frames go to its mocap, contact
                forces and stall events only to the log).
            keys: the cell's keys.
            speed: sim clock rate against real time (the most it runs at).
            held: the world steps only within the cell time granted on `clock_key` (a `tandem run`, whose
                coordinator grants it); False: it runs on by itself (a cell without a coordinator).
            run: run index under `seed`: run `i` is seeded as run `i` of the lockstep trials (`tandem trials`).
            hidden: bodies the tracker leaves out of every frame (a broken cell for `tandem check`'s tests).
            switched_off: robots whose emulated base is switched off: it answers nothing.
            ros2: the ROS 2 graph the bases and the tracker are on, instead of ptys and the bus's tracker key.
        """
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
        generators = run_generators([seed, run, 7])
        start = scenario.task.start
        robots = park_robots(scenario, part, start, self.checker, generators[2])
        sim = simulated_cell(scenario, part, seed, generators, start, robots)
        self.world, self.tracker, self._delay = sim.world, sim.tracker, sim.delay
        # Each daemon host's clock offset, for the daemons to apply to their wall clocks (`tandem daemon
        # --clock-offset`): nothing of the control reads it, `tandem check` measures it.
        self.clock_offsets_s = {
            rid: b.clock_offset_s for rid, b in zip(scenario.robot_ids, sim.errors.bases, strict=True)
        }
        self.hidden = hidden
        self.session = new_session()  # of the frames it publishes (`messages.freshness`)
        ctl = scenario.control
        self.substeps = max(1, round(scenario.tracker.rate_hz / ctl.rate_hz))
        self.dt_sub = 1.0 / (ctl.rate_hz * self.substeps)
        self.period_ns = period_ns(scenario)
        self.held = held
        self._lock = threading.Lock()
        self._travel = [[0.0, 0.0], [0.0, 0.0]]
        self.ros2 = ros2
        self.mocap: SimMocap | None = None
        self.emulators: list[SimBase]
        if ros2 is None:
            self.emulators = [
                Create2Emulator(
                    on_wheels=functools.partial(self._command, j), wheel_travel=functools.partial(self._odo, j)
                )
                for j in range(2)
            ]
        else:
            self.emulators = [
                SimDiffDrive(
                    ros2.connect,
                    rid,
                    dialect=ros2.dialect,
                    domain=ros2.domain,
                    on_twist=functools.partial(self._twist, j),
                )
                for j, rid in enumerate(scenario.robot_ids)
            ]
            self.mocap = SimMocap(ros2.connect, dialect=ros2.dialect, domain=ros2.domain)
        for rid, emu in zip(scenario.robot_ids, self.emulators, strict=True):
            if rid in switched_off:
                emu.switch_off()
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
        self.slowdowns = 0
        self.command_waits = 0
        self._free_wall_s = 0.0  # wall time the world was free to run (not held)
        self._free_sim_ns = 0  # sim time it advanced meanwhile
        self._held_s = 0.0
        self._grant = threading.Condition()
        self._granted_ns = 0  # a held world steps while its clock is before this
        self._misses = [0, 0]  # consecutive periods each robot's command did not come in time
        self._given_up = [False, False]  # robots whose commands stopped coming: not waited for until they resume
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

    def _twist(self, j: int, v: float, w: float) -> None:
        # A diff_drive_controller turns the Twist into wheel speeds with its configured (nominal) wheel base.
        half = 0.5 * w * self.scenario.base.wheel_base_m
        self._command(j, v - half, v + half)

    def start(self) -> None:
        """Start stepping the world."""
        # The emulators' threads hand the daemons' wheel commands to the world; with CPython's default 5 ms GIL
        # switch interval one may wait up to 5 ms of wall (100 ms of sim time at --speed 20) behind the stepping
        # thread. A shorter interval bounds that wait in this process. (Since the world waits for the commands,
        # `_await_commands`, a late one costs wall time only.)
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
        if self.mocap is not None:
            self.mocap.close()
        for rid, tally in zip(self.scenario.robot_ids, self.drives_per_period, strict=True):
            _log.info("%s: control periods by drive commands received in them: %s", rid, dict(sorted(tally.items())))

    def truth(self) -> SimTruth:
        """The true state now."""
        with self._lock:
            return SimTruth(self.world.t_ns, self.world.part_pose, self.touched)

    def grant(self, t_ns: int) -> None:
        """Let a held world run until its clock reaches `t_ns` (it stops at the first period boundary ≥ it)."""
        with self._grant:
            if t_ns > self._granted_ns:
                self._granted_ns = t_ns
                self._grant.notify_all()

    def on_clock(self, event: Event) -> None:
        """A clock grant from the coordinator (`clock_key`); other events there are ignored."""
        if event.kind == CLOCK_KIND:
            self.grant(event.t_ns)

    def clock_report(self) -> ClockReport:
        """How the clock kept its pace so far."""
        speed = self._free_sim_ns / NS / self._free_wall_s if self._free_wall_s > 0.0 else 0.0
        return ClockReport(self.overruns, self.slowdowns, self.command_waits, speed, self._held_s)

    def _wait_for_grant(self, t_ns: int) -> bool:
        """Block while a held world has used its grant (False: told to stop meanwhile)."""
        if not self.held:
            return True
        with self._grant:
            if self._granted_ns > t_ns:
                return True
            started = time.monotonic()
            while self._granted_ns <= t_ns:
                if self._stop.is_set():
                    return False
                self._grant.wait(0.05)
        self._held_s += time.monotonic() - started
        return True

    def _await_commands(self, seen: list[int]) -> None:
        """Wait until each robot's command for the coming period reached its base (at most `COMMAND_WAIT_S`).

        The daemons tick on the last frame of a period and answer with one Drive Direct each; `seen` holds each
        emulator's count when the last period started. A robot never commanded yet (its daemon not up), or one
        given up on, is not waited for; without frames (the tracker silenced) nobody can answer.
        """
        for j, (rid, emu) in enumerate(zip(self.scenario.robot_ids, self.emulators, strict=True)):
            if not (self.tracker_enabled and emu.drives > 0):
                seen[j] = emu.drives
                continue
            if emu.wait_for_drives(seen[j] + 1, 0.0 if self._given_up[j] else COMMAND_WAIT_S):
                if self._given_up[j]:
                    self._given_up[j] = False
                    _log.warning("%s: commands come again; the world waits for them", rid)
                self._misses[j] = 0
                drives = emu.drives
                # Drive Directs that came in for the period: 1 when each tick's command reached the world in time.
                self.drives_per_period[j][drives - seen[j]] += 1
                seen[j] = drives
                continue
            self.drives_per_period[j][0] += 1
            # The late command still comes (it will count for this period): the next period waits for its own.
            seen[j] = emu.drives + 1
            if self._given_up[j]:
                continue
            self.command_waits += 1
            self._misses[j] += 1
            if self._misses[j] >= GIVE_UP_WAITS:
                self._given_up[j] = True
                _log.warning(
                    "%s: no command in %d periods (%.1f s of wall each): the world goes on without waiting for it",
                    rid,
                    self._misses[j],
                    COMMAND_WAIT_S,
                )
            elif self._misses[j] == 1:
                _log.warning("%s: no command after %.1f s of wall at t = %.2f s", rid, COMMAND_WAIT_S, self.world.t_s)

    def controller_counts(self) -> dict[str, dict[str, int]]:
        """On a ROS 2 graph: what each simulated controller took and refused, by robot (else empty)."""
        return {
            rid: asdict(base.counts)
            for rid, base in zip(self.scenario.robot_ids, self.emulators, strict=True)
            if isinstance(base, SimDiffDrive)
        }

    def _ros2_period(self, t_ns: int, wheels: list[tuple[float, float]], frames: list[TrackerFrame]) -> None:
        """On a ROS 2 graph: each controller's odometry of the period's end, then the period's captures (outside
        the world's lock: a controller's brake hands its zero back to the world)."""
        assert self.mocap is not None
        b = self.scenario.base.wheel_base_m
        for base, (left, right) in zip(self.emulators, wheels, strict=True):
            assert isinstance(base, SimDiffDrive)
            base.step(t_ns, 0.5 * (left + right), (right - left) / b)
        if self.tracker_enabled:
            for frame in frames:
                poses = {body.name: (body.x_m, body.y_m, body.theta_rad) for body in frame.bodies}
                self.mocap.publish(frame.t_ns, poses)

    def _run(self) -> None:
        slow: tuple[float, float] | None = None  # a slowdown under way: since (wall [s], sim time [s])
        behind_wall = 0.0  # when the world was last behind its pace [s; monotonic]
        seen = [0, 0]
        # The pace: sim time `anchor_t_s` is due at wall time `anchor_wall`; re-anchored after a hold or a slowdown.
        anchor_wall, anchor_t_s = time.monotonic(), 0.0
        while not self._stop.is_set():
            held_s = self._held_s
            if not self._wait_for_grant(self.world.t_ns):
                return
            started = time.monotonic()
            if self._held_s != held_s:  # held by the coordinator: the pace starts over from here
                anchor_wall, anchor_t_s = started, self.world.t_s
            self._await_commands(seen)
            with self._lock:
                w = self.world
                w.solve(self.dt_sub * self.substeps)
                stalls = list(w.events)
                w.events.clear()
                frames = []
                for _ in range(self.substeps):
                    w.advance(self.dt_sub)
                    for j in range(len(w.robots)):
                        left, right = w.encoder_speeds(j)
                        self._travel[j][0] += left * self.dt_sub
                        self._travel[j][1] += right * self.dt_sub
                    self._pending.append((self._delay.delivery_ns(w.t_ns), self.tracker.capture(w.t_ns, w.truth())))
                    while self._pending and self._pending[0][0] <= w.t_ns:
                        frame = self._pending.popleft()[1]
                        # The frame says how late it leaves, on the sim clock, as a tracker that knows its capture
                        # time can; a hidden body is left out, as one the cameras lost.
                        bodies = tuple(b for b in frame.bodies if b.name not in self.hidden)
                        frames.append(
                            replace(frame, bodies=bodies, latency_ns=w.t_ns - frame.t_ns, session=self.session)
                        )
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
                t_s, t_ns = w.t_s, w.t_ns
                motions = [w.encoder_speeds(j) for j in range(len(w.robots))]
                forces = ContactForces(w.t_ns, w.contact_normals(), w.contact_tangentials())
            # The period's frames go out at once, then the next period waits for its time on the paced clock and
            # for the daemons' answers to the last of them (`_await_commands`): the world takes wheel commands only
            # between periods. Spreading the frames over the period, as a real tracker would, only cost a sleep per
            # frame (100 a sim second). Only the wall instant a frame leaves changes, not its content or stamp.
            if self.ros2 is not None:
                self._ros2_period(t_ns, motions, frames)
            if self.bus is not None:
                if self.tracker_enabled:
                    for frame in frames:
                        self.bus.publish(self.keys.tracker_frame, frame)
                self.bus.publish(self.keys.sim_contacts, forces)
            for event in stalls:
                _log.warning("%s: %s", event.source, event.detail)
                if self.bus is not None:
                    self.bus.publish(self.keys.events_from(SIM), event)
            now = time.monotonic()
            lag = now - (anchor_wall + (t_s - anchor_t_s) / self.speed)
            if lag > SLOWDOWN_S:
                # Behind the paced clock: the clock slows down from here instead of catching up in a burst.
                self.overruns += 1
                anchor_wall, anchor_t_s = now, t_s
                behind_wall = now
                if slow is None:  # once per episode: when it began, and (below) when it ended and how slow it ran
                    slow = (now, t_s)
                    self.slowdowns += 1
                    _log.warning(
                        "sim clock slowed down at t = %.2f s: this host cannot keep --speed %g", t_s, self.speed
                    )
            elif slow is not None and now - behind_wall > EPISODE_END_S:
                _log.warning(
                    "sim clock back at --speed %g at t = %.2f s: it ran at %.1f for %.1f s of wall",
                    self.speed,
                    t_s,
                    (t_s - slow[1]) / max(now - slow[0], 1e-9),
                    now - slow[0],
                )
                slow = None
            if lag < 0.0 and self._stop.wait(-lag):
                return
            self._free_wall_s += time.monotonic() - started
            self._free_sim_ns += self.period_ns
