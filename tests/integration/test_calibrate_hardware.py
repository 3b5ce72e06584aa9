"""`tandem calibrate --backend hardware`'s drive on a base it reaches through the real serial driver.

The "hardware" is a Create 2 emulator on a pty, and a tracker made for the test: a thread that moves the base as
the world would (each wheel at its own scale of the speed the emulator was commanded, ramped at the base's
acceleration; a unicycle on a wheel base 4 % off the data sheet's), sees its marker 3 cm off the axle and turned
4°, and publishes each pose on the cell's bus 40 ms after it happened. The drive and the fit must find all of it.
Both run on one clock three times as fast as the wall (the pattern's 36 s in 12 s).
"""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from drivers.create2.driver import Create2Driver
from estimator.base_calibration import HOME, calibration_pattern, fit_base
from messages.keys import CellKeys
from messages.tracker import BodyPose, TrackerFrame
from sim_backend.create2_emulator import Create2Emulator
from tandem.bus.session import Bus
from tandem.config.scenario_file import load_scenario
from tandem.run.calibration_hw import drive_base, hardware_bus

REPO = Path(__file__).resolve().parents[2]
TINY = REPO / "tests" / "data" / "tiny_task.toml"
SPEEDUP = 3.0
TRUTH: dict[str, float] = {"left_scale": 1.025, "right_scale": 0.98, "wheel_base_m": 0.235 * 1.04, "latency_s": 0.04}
MARKER = (0.03, -0.01, math.radians(4.0))

pytestmark = pytest.mark.slow


class Clock:
    """Monotonic time since the test began, SPEEDUP times as fast [s]."""

    def __init__(self) -> None:
        self.t0 = time.monotonic()

    def __call__(self) -> float:
        return SPEEDUP * (time.monotonic() - self.t0)

    def sleep(self, seconds: float) -> None:
        time.sleep(seconds / SPEEDUP)


@dataclass(frozen=True)
class BaseTruth:
    """What the test's world does with a base: wheel scales, wheel base, marker (x, y, θ), tracker latency."""

    left_scale: float = 1.0
    right_scale: float = 1.0
    wheel_base_m: float = 0.235
    marker: tuple[float, float, float] = (0.0, 0.0, 0.0)
    latency_s: float = 0.0


ERRORS = BaseTruth(TRUTH["left_scale"], TRUTH["right_scale"], TRUTH["wheel_base_m"], MARKER, TRUTH["latency_s"])


class KinematicTracker(threading.Thread):
    """The world and its tracker: each base moved by its commanded wheel speeds, its marker published late."""

    def __init__(
        self,
        bases: dict[str, tuple[Create2Emulator, BaseTruth, tuple[float, float, float]]],
        bus: Bus,
        keys: CellKeys,
        clock: Clock,
        accel_m_s2: float,
        step_s: float = 0.005,
    ) -> None:
        super().__init__(daemon=True)
        self.bases, self.bus, self.keys, self.clock, self.accel, self.step = bases, bus, keys, clock, accel_m_s2, step_s
        self.poses = {rid: list(start) for rid, (_e, _t, start) in bases.items()}
        self.speeds = {rid: [0.0, 0.0] for rid in bases}
        self.stop = threading.Event()
        self.stamps: list[float] = []  # capture time of each frame published [s]

    def run(self) -> None:
        pending: list[tuple[float, BodyPose]] = []
        last = self.clock()
        seq = 0
        latency = max(t.latency_s for _e, t, _s in self.bases.values())
        next_step = last
        while not self.stop.is_set():
            next_step += self.step  # a steady cadence: late steps are followed by early ones
            self.clock.sleep(max(0.0, next_step - self.clock()))
            now = self.clock()
            dt, last = now - last, now
            for rid, (emulator, truth, _start) in self.bases.items():
                left_cmd, right_cmd = (v / 1000.0 for v in emulator.wheel_speeds_mm_s)
                speeds = self.speeds[rid]
                for j, target in enumerate((truth.left_scale * left_cmd, truth.right_scale * right_cmd)):
                    step = self.accel * dt
                    speeds[j] += max(-step, min(step, target - speeds[j]))
                v = 0.5 * (speeds[0] + speeds[1])
                w = (speeds[1] - speeds[0]) / truth.wheel_base_m
                x, y, th = self.poses[rid]
                x, y, th = (
                    x + v * math.cos(th + 0.5 * w * dt) * dt,
                    y + v * math.sin(th + 0.5 * w * dt) * dt,
                    th + w * dt,
                )
                self.poses[rid] = [x, y, th]
                mx, my, mth = truth.marker
                mark = (x + math.cos(th) * mx - math.sin(th) * my, y + math.sin(th) * mx + math.cos(th) * my, th + mth)
                pending.append((now, BodyPose(rid, mark[0], mark[1], math.remainder(mark[2], 2 * math.pi))))
            due = [p for p in pending if p[0] <= now - latency]
            pending = pending[len(due) :]
            for captured in sorted({t for t, _b in due}):
                seq += 1
                bodies = tuple(b for t, b in due if t == captured)
                self.bus.publish(self.keys.tracker_frame, TrackerFrame(round(captured * 1e9), seq, bodies))
                self.stamps.append(captured)


def test_the_hardware_drive_and_the_fit_find_the_bases_errors(tmp_path: Path) -> None:
    clock = Clock()
    with Create2Emulator(clock=clock) as base:
        cell = tmp_path / "cell.toml"
        cell.write_text(
            f'extends = "{TINY}"\nname = "hw_cal"\n\n[hardware]\ncell = "hwcal"\n'
            f'ports = {{ r1 = "{base.port}" }}\nlisten = ["tcp/127.0.0.1:0"]\n'
        )
        scenario = load_scenario(cell)
        pattern = calibration_pattern(0.6, scenario.robot.radius_m, scenario.base.wheel_base_m, repeats=1)
        assert HOME in pattern
        tracker: list[KinematicTracker] = []

        def start_tracker(bus: Bus, keys: CellKeys) -> None:
            bases = {"r1": (base, ERRORS, (1.0, 1.0, 0.3))}
            tracker.append(KinematicTracker(bases, bus, keys, clock, scenario.base.wheel_accel_max_m_s2))
            tracker[0].start()

        def driver(port: str) -> Create2Driver:
            return Create2Driver(port, clock_ns=lambda: round(clock() * 1e9))

        try:
            with hardware_bus(scenario, None, True, start_tracker) as (bus, keys):
                drive = drive_base(
                    scenario, "r1", pattern, bus, keys, 0.6, driver, clock, clock.sleep, tracking_timeout_s=1.0
                )
        finally:
            for t in tracker:
                t.stop.set()
        assert base.wheel_speeds_mm_s == (0, 0)  # stopped at the end
    rec = drive.recording
    assert rec.command_t_s[-1] > 25.0
    assert len(rec.pose_t_s) > 2000
    assert drive.farthest_m < 0.6 - scenario.robot.radius_m
    fit = fit_base(rec, scenario.base.wheel_base_m, scenario.base.wheel_accel_max_m_s2)
    got = dict(
        zip(("left_scale", "right_scale", "wheel_base_m", "mx", "my", "mth", "latency_s"), fit.values, strict=True)
    )
    assert got["left_scale"] == pytest.approx(TRUTH["left_scale"], abs=0.01)
    assert got["right_scale"] == pytest.approx(TRUTH["right_scale"], abs=0.01)
    assert got["wheel_base_m"] == pytest.approx(TRUTH["wheel_base_m"], abs=0.006)
    assert got["mx"] == pytest.approx(MARKER[0], abs=0.005)
    assert got["my"] == pytest.approx(MARKER[1], abs=0.005)
    assert math.degrees(got["mth"]) == pytest.approx(math.degrees(MARKER[2]), abs=1.0)
    # The tracker's 40 ms and the pty's and the loop's own delays, on the test's clock.
    assert got["latency_s"] == pytest.approx(TRUTH["latency_s"], abs=0.02)


def test_the_parts_marker_on_hardware_is_the_tracked_pose_seen_from_where_the_part_lies(tmp_path: Path) -> None:
    """The motioncapture mock holds the part's marker at (9.3, 1.6, 0°); the user laid the part at (9.28, 1.62,
    2°): the marker sits at that offset, seen from the part's frame."""
    mock = "lshape(9.3,1.6,0,1,0,0,0);robot1(8.3,1.9,0,1,0,0,0);robot2(8.3,0.8,0,1,0,0,0)"
    cell = tmp_path / "cell.toml"
    cell.write_text(
        f'extends = "{TINY}"\nname = "hw_part"\n\n[hardware]\ncell = "hwpart"\nlisten = ["tcp/127.0.0.1:0"]\n\n'
        '[hardware.tracker]\nsystem = "mock"\nhost = "localhost"\n'
        'bodies = { part = "lshape", r1 = "robot1", r2 = "robot2" }\n'
        f'options = {{ rigid_bodies = "{mock}" }}\n'
    )
    out = tmp_path / "calibrated.toml"
    args = ["calibrate", str(cell), "--part", "--at", "9.28", "1.62", "2", "--backend", "hardware", "--out", str(out)]
    proc = subprocess.run(
        [sys.executable, "-m", "tandem.cli", *args, "--json"], capture_output=True, text=True, check=False
    )
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["frames"] > 100
    c, s = math.cos(math.radians(2.0)), math.sin(math.radians(2.0))
    dx, dy = 9.3 - 9.28, 1.6 - 1.62
    assert report["marker"] == pytest.approx([c * dx + s * dy, -s * dx + c * dy, -2.0], abs=1e-6)
    assert load_scenario(out).calibration_of("part").marker == pytest.approx(
        (report["marker"][0], report["marker"][1], math.radians(-2.0))
    )
    # A robot whose base is not plugged into this machine is refused, saying where to calibrate it.
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "tandem.cli",
            "calibrate",
            str(cell),
            "--robot",
            "r1",
            "--backend",
            "hardware",
            "--out",
            str(tmp_path / "r1.toml"),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert "robot 'r1' has no serial port in [hardware].ports" in proc.stderr
    assert not (tmp_path / "r1.toml").exists()


class WallClock(Clock):
    """The wall's own pace: the daemons run on it."""

    def __call__(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        time.sleep(seconds)


def test_the_start_skew_on_hardware_comes_from_both_daemons_and_the_tracker(tmp_path: Path) -> None:
    """Both daemons started as a run starts them, on two pty emulators, one common start: each robot's onset is
    fitted to the test tracker's poses (100 Hz, 10 ms late), and the skew is within a control period."""
    from tandem.run.calibration_hw import measure_skew

    clock = WallClock()
    with Create2Emulator() as b1, Create2Emulator() as b2:
        cell = tmp_path / "cell.toml"
        cell.write_text(
            f'extends = "{TINY}"\nname = "hw_skew"\n\n[hardware]\ncell = "hwskew"\n'
            f'ports = {{ r1 = "{b1.port}", r2 = "{b2.port}" }}\nlisten = ["tcp/127.0.0.1:0"]\n'
        )
        scenario = load_scenario(cell)
        tracker: list[KinematicTracker] = []
        late = BaseTruth(latency_s=0.01)

        def start_tracker(bus: Bus, keys: CellKeys) -> None:
            bases = {"r1": (b1, late, (8.3, 1.9, math.pi)), "r2": (b2, late, (8.3, 0.8, math.pi))}
            accel = scenario.base.wheel_accel_max_m_s2
            tracker.append(KinematicTracker(bases, bus, keys, clock, accel, step_s=0.01))
            tracker[0].start()

        try:
            measured = measure_skew(scenario, cell, [], None, False, start_tracker)
        finally:
            for t in tracker:
                t.stop.set()
        assert b1.wheel_speeds_mm_s == (0, 0)  # the e-stop after the measurement
        assert b2.wheel_speeds_mm_s == (0, 0)
        moved = [
            math.hypot(p[0] - x, p[1] - y)
            for p, x, y in zip(tracker[0].poses.values(), (8.3, 8.3), (1.9, 0.8), strict=True)
        ]
    assert all(0.05 < m < 0.3 for m in moved), moved
    skew = measured.skew
    period = 1.0 / scenario.control.rate_hz
    # Each daemon's first moving command at its first tick from when the motion was due (cell clock): the daemons
    # tick on every 4th frame, so within 4 of the tracker's frame intervals (the longest one, on a busy host).
    stamps = tracker[0].stamps
    ticks_apart = 4 * max(b - a for a, b in itertools.pairwise(stamps))
    assert all(t is not None and 0.0 <= t <= ticks_apart for t in measured.command_onsets_s.values()), measured
    first = [t for t in measured.command_onsets_s.values() if t is not None]
    assert abs(first[0] - first[1]) <= period + 0.005  # the same tick (a frame lost on the way: the next one)
    # Each onset within a control period and the tracker's latency of the common start; the two within a period.
    assert all(-0.02 < t < period + 0.06 for t in skew.onsets_s), skew
    assert skew.skew_s <= period + 0.005
    assert skew.lead_m < scenario.errors.E_d_m
