"""`tandem tracker --system ros2`: a simulated mocap driver on a ROS 2 graph (its own router on loopback), the
bridge publishing Tandem's tracker frames on the cell's bus (another router), from each of the three sources."""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys
import threading
from collections.abc import Iterator

import pytest

from drivers.ros2.tracker import Ros2PoseSource
from messages.tracker import TrackerFrame
from sim_backend.ros2_mocap import SimMocap
from tandem.bus.session import Bus, BusConfig

pytestmark = pytest.mark.slow

POSES = {"lshape": (2.0, 3.5, 0.3), "create1": (1.0, 3.6, -1.0), "create2": (3.0, 3.4, math.pi - 0.1)}


def router() -> Bus:
    return Bus(BusConfig(mode="router", listen=("tcp/127.0.0.1:0",), adminspace=True))


def local(bus: Bus) -> str:
    return next(loc for loc in bus.locators() if "127.0.0.1" in loc)


@pytest.fixture
def graph() -> Iterator[str]:
    with router() as bus:
        yield local(bus)


@pytest.mark.parametrize(
    ("source", "bodies"),
    [
        (
            "pose",
            {"part": "/vrpn_mocap/lshape/pose", "r1": "/vrpn_mocap/create1/pose", "r2": "/vrpn_mocap/create2/pose"},
        ),
        ("named", {"part": "lshape", "r1": "create1", "r2": "create2"}),
        ("tf", {"part": "lshape", "r1": "create1", "r2": "create2"}),
    ],
)
def test_each_ros2_source_gives_tracker_frames_of_every_body(graph: str, source: str, bodies: dict[str, str]) -> None:
    with SimMocap(graph, lambda: dict(POSES), source=source) as mocap:
        mocap.start()
        tracker = Ros2PoseSource(graph, bodies, source=source, rate_hz=50.0)
        try:
            frames = [tracker.next_frame()[0] for _ in range(25)]
        finally:
            tracker.close()
    full = [f for f in frames if len(f.bodies) == 3]
    assert len(full) >= 15, [len(f.bodies) for f in frames]
    last = full[-1]
    for cell, name in (("part", "lshape"), ("r1", "create1"), ("r2", "create2")):
        pose = last.get(cell)
        assert pose is not None
        assert (pose.x_m, pose.y_m) == pytest.approx(POSES[name][:2])
        assert pose.theta_rad == pytest.approx(POSES[name][2], abs=1e-9)
    # Stamped on this host's monotonic clock at 50 Hz; the mocap's ROS stamps give a latency of well under 1 s.
    gaps = [(b.t_ns - a.t_ns) / 1e9 for a, b in itertools.pairwise(frames)]
    assert sum(gaps) / len(gaps) == pytest.approx(0.02, abs=0.005)
    assert all(0 < f.latency_ns < 200_000_000 for f in full)


def test_samples_without_an_attachment_are_refused(graph: str) -> None:
    with SimMocap(graph, lambda: dict(POSES), attachment=False) as mocap:
        mocap.start()
        tracker = Ros2PoseSource(graph, {"part": "/vrpn_mocap/lshape/pose"}, rate_hz=50.0)
        try:
            frames = [tracker.next_frame()[0] for _ in range(10)]
        finally:
            tracker.close()
    assert all(f.bodies == () for f in frames)
    assert tracker.refused > 5
    assert tracker.missing["part"] == 10


def test_the_tracker_command_bridges_a_ros2_graph_onto_the_cell_bus(graph: str) -> None:
    with router() as cell, SimMocap(graph, lambda: dict(POSES), source="named") as mocap:
        mocap.start()
        got: list[TrackerFrame] = []
        seen = threading.Event()

        def on_frame(_key: str, frame: TrackerFrame) -> None:
            got.append(frame)
            if len(got) >= 20:
                seen.set()

        cell.subscribe("tandem/lab/tracker/frame", TrackerFrame, on_frame)
        cmd = [
            sys.executable,
            "-m",
            "tandem.cli",
            "tracker",
            "--system",
            "ros2",
            "--host",
            graph,
            "--bodies",
            "part=lshape,r1=create1,r2=create2",
            "--option",
            "source=named",
            "--cell",
            "lab",
            "--connect",
            local(cell),
            "--frames",
            "60",
            "--json",
        ]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=False)
        assert proc.returncode == 0, proc.stderr
        assert seen.wait(5.0)
        report = json.loads(proc.stdout.strip().splitlines()[-1])
        assert report["frames"] == 60
    assert {b.name for b in got[-1].bodies} == {"part", "r1", "r2"}
    assert got[-1].get("r2") is not None
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "tandem.cli",
            "tracker",
            "--system",
            "ros2",
            "--host",
            graph,
            "--bodies",
            "part=x",
            "--option",
            "speed=3",
            "--connect",
            "tcp/127.0.0.1:1",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2
    assert "--option speed: --system ros2 takes source, dialect, domain, topic, world, rate_hz" in proc.stderr
