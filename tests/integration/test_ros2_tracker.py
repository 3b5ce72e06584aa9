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
from tests.integration.waiting import wait_for

pytestmark = pytest.mark.slow

POSES = {"lshape": (2.0, 3.5, 0.3), "create1": (1.0, 3.6, -1.0), "create2": (3.0, 3.4, math.pi - 0.1)}


def router() -> Bus:
    return Bus(BusConfig(mode="router", listen=("tcp/127.0.0.1:0",), adminspace=True))


def local(bus: Bus) -> str:
    return next(loc for loc in bus.locators() if "127.0.0.1" in loc)


def _frames(tracker: Ros2PoseSource, n: int) -> list[TrackerFrame]:
    out = []
    for _ in range(n):
        frame, _events = tracker.next_frame()
        assert frame is not None
        out.append(frame)
    return out


def _wait_for_subscriber(mocap: SimMocap, topic: str) -> None:
    """Until the tracker's subscription of `topic` reached the graph (a put before it would be lost)."""
    publisher = mocap.session.declare_publisher(mocap.key(topic, "geometry_msgs/msg/PoseStamped"))
    try:
        assert wait_for(lambda: publisher.matching_status.matching, timeout=5.0), topic
    finally:
        publisher.undeclare()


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
            frames = _frames(tracker, 25)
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
            frames = _frames(tracker, 10)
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
    # The mocap publishes at the bridge's own 100 Hz: on a loaded host a period can pass without a pose (a frame
    # that leaves the bodies out, never one that repeats them); most frames have all three.
    full = [f for f in got if {b.name for b in f.bodies} == {"part", "r1", "r2"}]
    assert len(full) >= len(got) // 2, [len(f.bodies) for f in got]
    assert full[-1].get("r2") is not None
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


def test_on_the_stamps_clock_each_capture_is_one_frame_stamped_and_numbered_by_its_capture_time(graph: str) -> None:
    """`clock=stamp`: the frames carry the captures' own (here 0-based, sim) stamps and their period numbers; a
    capture a body is missing from goes out without it once that body's next pose came; nothing comes: None."""
    bodies = {"part": "/vrpn_mocap/lshape/pose", "r1": "/vrpn_mocap/create1/pose"}
    ms = 1_000_000
    with SimMocap(graph) as mocap:
        tracker = Ros2PoseSource(graph, bodies, rate_hz=100.0, clock="stamp")
        try:
            assert tracker.next_frame()[0] is None  # nothing published yet: no frame, after a short wait
            for topic in bodies.values():
                _wait_for_subscriber(mocap, topic)
            for k in range(1, 6):
                poses = {"lshape": (1.0 + k, 2.0, 0.1), "create1": (0.5, 0.5, 0.0)}
                if k == 3:
                    del poses["create1"]  # lost by the cameras in this capture
                mocap.publish(k * 10 * ms + 7, poses)
            frames = _frames(tracker, 5)
        finally:
            tracker.close()
    assert [f.t_ns for f in frames] == [k * 10 * ms + 7 for k in range(1, 6)]
    assert [f.seq for f in frames] == [1, 2, 3, 4, 5]
    assert [len(f.bodies) for f in frames] == [2, 2, 1, 2, 2]
    assert [f.get("part").x_m for f in frames] == [2.0, 3.0, 4.0, 5.0, 6.0]  # type: ignore[union-attr]
    assert tracker.missing == {"part": 0, "r1": 1}
