"""`tandem run --ros2-out ENDPOINT`: the run's state as ROS 2 topics, for RViz, rqt and Foxglove on a ROS 2 graph.

A tap on the run's bus (attached like the recorder) republishes, under the namespace `/tandem`:

| topic | type | from |
|---|---|---|
| `/tandem/<body>/pose` | `geometry_msgs/msg/PoseStamped` | every body of each `Estimate` (frame `world`) |
| `/tandem/plan` | `nav_msgs/msg/Path` | the part's planned path (`Plan`) |
| `/tandem/scene` | `visualization_msgs/msg/MarkerArray` | walls, obstacles, the part at its goal (each plan) |
| `/tandem/events` | `std_msgs/msg/String` | every `Event`, as `source kind: detail` |

Stamps are this machine's wall clock (ROS time). Off unless asked for.
"""

from __future__ import annotations

from typing import Any

from drivers.ros2.messages import (
    MARKER_ARRAY,
    PATH,
    POSE_STAMPED,
    STRING,
    Outline,
    PlanarPose,
    encode_outlines,
    encode_path,
    encode_pose_stamped,
    encode_string,
)
from drivers.ros2.node import Ros2Node
from geometry.part import PartGeometry
from geometry.se2 import to_world
from messages.control import Event
from messages.keys import CellKeys
from messages.runtime import Estimate, Plan
from messages.scenario import Scenario

NAMESPACE = "/tandem"
WORLD = "world"


def scene_outlines(scenario: Scenario) -> list[Outline]:
    """The workspace's walls, its obstacles, and the part's outline at its goal (when the scenario has a task)."""
    out: list[Outline] = []
    if scenario.workspace is not None:
        x0, y0, x1, y1 = scenario.workspace.bounds_m
        out.append(Outline("workspace", 0, ((x0, y0), (x1, y0), (x1, y1), (x0, y1)), (0.6, 0.6, 0.6, 1.0)))
        out += [
            Outline("obstacles", k, tuple(o.vertices_m), (0.8, 0.2, 0.2, 1.0))
            for k, o in enumerate(scenario.workspace.obstacles)
        ]
    if scenario.task is not None:
        part = PartGeometry.from_spec(scenario.part)
        goal = tuple(to_world(scenario.task.goal, float(vx), float(vy)) for vx, vy in part.vertices)
        out.append(Outline("goal", 0, goal, (0.2, 0.8, 0.2, 1.0)))
    return out


class Ros2Out:
    """The tap: decodes the cell's estimates, plans and events and publishes them on the ROS 2 graph."""

    def __init__(self, connect: str, scenario: Scenario, *, dialect: str = "rmw_zenoh", domain: int = 0) -> None:
        """Join the ROS 2 graph at `connect` as the node `/tandem/tandem_run`.

        Raises:
            ConnectionError: no router answered at `connect`.
        """
        self.scenario = scenario
        self.node = Ros2Node(connect, "tandem_run", dialect=dialect, domain=domain, namespace=NAMESPACE)
        self.published = 0

    def attach(self, bus: Any, keys: CellKeys) -> None:
        """Subscribe to the cell's estimates, plans and events (`bus`: a `tandem.bus.session.Bus`)."""
        bus.subscribe(keys.estimate, Estimate, lambda _k, e: self.on_estimate(e))
        bus.subscribe(keys.plan, Plan, lambda _k, p: self.on_plan(p))
        bus.subscribe(keys.events, Event, lambda _k, e: self.on_event(e))

    def _put(self, topic: str, ros_type: str, data: bytes) -> None:
        self.node.publish(topic, ros_type, data)
        self.published += 1

    def on_estimate(self, estimate: Estimate) -> None:
        """Every body's pose."""
        now = self.node.wall_ns()
        for body in estimate.bodies:
            pose = PlanarPose(now, WORLD, body.x_m, body.y_m, body.theta_rad)
            self._put(f"{NAMESPACE}/{body.name}/pose", POSE_STAMPED, encode_pose_stamped(pose))

    def on_plan(self, plan: Plan) -> None:
        """The planned path, and the scene with it."""
        now = self.node.wall_ns()
        path = [(float(x), float(y), float(th)) for x, y, th in plan.path]
        self._put(f"{NAMESPACE}/plan", PATH, encode_path(now, WORLD, path))
        self._put(f"{NAMESPACE}/scene", MARKER_ARRAY, encode_outlines(now, WORLD, scene_outlines(self.scenario)))

    def on_event(self, event: Event) -> None:
        """An event, as one line of text."""
        self._put(f"{NAMESPACE}/events", STRING, encode_string(f"{event.source} {event.kind}: {event.detail}"))

    def close(self) -> None:
        """Leave the graph."""
        self.node.close()
