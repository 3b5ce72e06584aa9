"""`tandem run --ros2-out`: the run's estimates, plan, scene and events as ROS 2 topics, read back by a ROS 2-side
subscriber (rmw_zenoh keys, each sample with its attachment) on the graph's own router."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest

from drivers.ros2.messages import (
    MARKER_ARRAY,
    PATH,
    POSE_STAMPED,
    STRING,
    decode_outlines,
    decode_path,
    decode_pose_stamped,
    decode_string,
)
from drivers.ros2.rmw_zenoh import Attachment, topic_key
from messages.control import Event
from messages.keys import CellKeys
from messages.runtime import BodyState, Estimate, Plan
from tandem.bus.session import Bus, BusConfig
from tandem.config.scenario_file import load_scenario
from tandem.run.ros2_out import Ros2Out
from tests.integration.waiting import wait_for

pytestmark = pytest.mark.slow


def router() -> Bus:
    return Bus(BusConfig(mode="router", listen=("tcp/127.0.0.1:0",), adminspace=True))


@pytest.fixture
def two_buses() -> Iterator[tuple[Bus, Bus, str]]:
    with router() as cell, router() as graph:
        yield cell, graph, next(loc for loc in graph.locators() if "127.0.0.1" in loc)


def test_estimates_plan_scene_and_events_reach_the_ros2_graph(two_buses: tuple[Bus, Bus, str]) -> None:
    cell, graph, locator = two_buses
    scenario = load_scenario("assembly")
    got: dict[str, list[tuple[bytes, Attachment]]] = {}
    lock = threading.Lock()

    def listen(topic: str, ros_type: str) -> None:
        def on_sample(sample: Any) -> None:
            att = Attachment.decode(sample.attachment.to_bytes())
            with lock:
                got.setdefault(topic, []).append((sample.payload.to_bytes(), att))

        graph.session.declare_subscriber(topic_key(0, topic, ros_type), on_sample)

    listen("/tandem/part/pose", POSE_STAMPED)
    listen("/tandem/plan", PATH)
    listen("/tandem/scene", MARKER_ARRAY)
    listen("/tandem/events", STRING)
    keys = CellKeys("sim")
    out = Ros2Out(locator, scenario)
    out.attach(cell, keys)
    try:
        time.sleep(0.3)  # the declarations reach the routers
        body = BodyState("part", 2.0, 3.5, 0.25, 0.0, 0.0, 0.0, 0.0, False)
        for _ in range(3):
            cell.publish(keys.estimate, Estimate(10, (body,)))
        cell.publish(keys.plan, Plan(10, "assembly", ((2.0, 3.5, 0.0), (2.5, 3.5, 0.1), (3.0, 3.2, 0.2)), (), 0.1))
        cell.publish(keys.events_from("coordinator"), Event(10, "coordinator", "primitive", "x+ d=0.300 m"))
        assert wait_for(lambda: len(got) == 4 and len(got["/tandem/part/pose"]) == 3, timeout=5.0), sorted(got)
    finally:
        out.close()
    poses = [decode_pose_stamped(d) for d, _a in got["/tandem/part/pose"]]
    assert (poses[-1].frame_id, poses[-1].x_m, poses[-1].y_m) == ("world", 2.0, 3.5)
    assert poses[-1].yaw_rad == pytest.approx(0.25)
    # rmw_zenoh's attachment: a sequence per publisher and the wall-clock time of the sample.
    assert [a.sequence for _d, a in got["/tandem/part/pose"]] == [1, 2, 3]
    assert abs(got["/tandem/part/pose"][-1][1].source_ns - time.time_ns()) < 10_000_000_000
    frame, path = decode_path(got["/tandem/plan"][0][0])
    assert frame == "world"
    assert [p[:2] for p in path] == [(2.0, 3.5), (2.5, 3.5), (3.0, 3.2)]
    scene = decode_outlines(got["/tandem/scene"][0][0])
    namespaces = [ns for ns, _id, _pts in scene]
    assert scenario.workspace is not None
    assert namespaces.count("obstacles") == len(scenario.workspace.obstacles) > 0
    assert "workspace" in namespaces
    assert "goal" in namespaces
    assert decode_string(got["/tandem/events"][0][0]) == "coordinator primitive: x+ d=0.300 m"
