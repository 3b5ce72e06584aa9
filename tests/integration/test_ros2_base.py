"""The `ros2` base against a simulated `diff_drive_controller`, over a real Zenoh router on loopback, in both
dialects: commands reach it as Twists with rmw_zenoh's attachment, its odometry comes back as wheel travel, the
controller brakes by itself 0.5 s after the last command and the driver's dead-man after 0.2 s, a sample without
an attachment is dropped, and the driver's node and endpoints are in the ROS 2 graph's liveliness tokens."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest

from drivers.ros2.base import Ros2Base
from drivers.ros2.messages import encode_twist_stamped
from drivers.ros2.rmw_zenoh import topic_key
from sim_backend.ros2_diff_drive import SimDiffDrive
from tandem.bus.session import Bus, BusConfig
from tests.integration.waiting import wait_for

pytestmark = pytest.mark.slow


@pytest.fixture
def graph() -> Iterator[tuple[Bus, str]]:
    """A Zenoh router on loopback: the ROS 2 graph's `rmw_zenohd` (or the DDS bridge's router)."""
    with Bus(BusConfig(mode="router", listen=("tcp/127.0.0.1:0",), adminspace=True)) as bus:
        (locator,) = [loc for loc in bus.locators() if "127.0.0.1" in loc]
        yield bus, locator


def drive_for(base: Ros2Base, left: float, right: float, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        base.drive(left, right)
        base.poll()
        time.sleep(0.04)


@pytest.mark.parametrize("dialect", ["rmw_zenoh", "bridge"])
def test_the_ros2_base_drives_a_diff_drive_controller_and_reads_its_odometry(
    graph: tuple[Bus, str], dialect: str
) -> None:
    _bus, locator = graph
    with SimDiffDrive(locator, "/r1", dialect=dialect) as robot:
        robot.start()
        base = Ros2Base(f"ros2:/r1?connect={locator}&dialect={dialect}&wheel_base_m=0.3")
        base.wake()
        try:
            assert wait_for(lambda: base.poll() != [] or base.frames > 0, timeout=5.0), "no odometry"
            # Straight at 0.1 m/s for a second, then a turn in place at 0.5 rad/s (wheels ∓0.075 m/s).
            drive_for(base, 0.1, 0.1, 1.0)
            assert robot.pose[0] == pytest.approx(0.1, abs=0.02)
            assert abs(robot.pose[1]) < 1e-9
            drive_for(base, -0.075, 0.075, 1.0)
            assert robot.pose[2] == pytest.approx(0.5, abs=0.1)
            base.drive(0.0, 0.0)
            time.sleep(0.2)
            samples = base.poll()
            assert samples, "odometry stopped"
            # The odometry's twist, integrated into wheel travel: 100 mm straight, then ±75 mm.
            assert samples[-1].left_mm == pytest.approx(100.0 - 75.0, abs=15.0)
            assert samples[-1].right_mm == pytest.approx(100.0 + 75.0, abs=15.0)
            assert robot.counts.commands > 40
            assert robot.counts.no_attachment == 0
            # The controller's own timeout: no command for 0.5 s and it brakes.
            base._publisher.put(b"")  # not a command: ignored, not a fresh one
            robot_counts = robot.counts.timeouts
            base.drive(0.1, 0.1)
            assert wait_for(lambda: robot.counts.timeouts > robot_counts, timeout=2.0)
            assert robot.v == 0.0
            # The driver's dead-man answers first when it is serviced: zero 0.2 s after the last command.
            base.drive(0.1, 0.1)
            time.sleep(0.25)
            base.service(time.monotonic_ns())
            assert base.counters.deadman_stops == 1
            assert wait_for(lambda: robot.v == 0.0, timeout=1.0)
        finally:
            base.close()
        assert robot.v == 0.0  # close() sent zero


def test_rmw_zenoh_samples_without_an_attachment_are_dropped_and_the_driver_is_in_the_graph(
    graph: tuple[Bus, str],
) -> None:
    bus, locator = graph
    with SimDiffDrive(locator, "/r2") as robot:
        robot.start()
        base = Ros2Base(f"ros2:/r2?connect={locator}")
        base.wake()
        try:
            # A publisher that forgets the attachment (what a plain Zenoh put looks like) moves nothing.
            key = topic_key(0, "/r2/cmd_vel", "geometry_msgs/msg/TwistStamped")
            for _ in range(5):
                bus.session.put(key, encode_twist_stamped(0.2, 0.0, time.time_ns(), "base_link"))
            assert wait_for(lambda: robot.counts.no_attachment >= 5, timeout=2.0)
            assert robot.v == 0.0
            # `ros2 node list` / `ros2 topic list` read these tokens.
            tokens = sorted(str(r.ok.key_expr) for r in bus.session.liveliness().get("@ros2_lv/0/**") if r.ok)
            ours = [t for t in tokens if "/tandem_r2" in t]
            assert sorted(t.split("/")[5] for t in ours) == ["MP", "MS", "NN"]
            assert any("/%r2%cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/RIHS01_" in t for t in ours)
            assert any("/%r2%odom/nav_msgs::msg::dds_::Odometry_/RIHS01_" in t for t in ours)
            assert any("/diff_drive_controller/%r2%cmd_vel/" in t for t in tokens)
        finally:
            base.close()


def test_an_unreachable_graph_is_a_port_error_naming_it() -> None:
    from drivers.errors import PortOpenError

    base = Ros2Base("ros2:/r1?connect=tcp/127.0.0.1:1")
    with pytest.raises(PortOpenError, match=r"no Zenoh router of the ROS 2 graph answered at tcp/127\.0\.0\.1:1"):
        base.wake()
    with pytest.raises(ValueError, match="unknown key 'speed'"):
        Ros2Base("ros2:/r1?speed=3")
    with pytest.raises(ValueError, match="dialect must be one of rmw_zenoh, bridge"):
        Ros2Base("ros2:/r1?dialect=dds")
