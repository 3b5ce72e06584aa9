"""`tandem run --foxglove [HOST:]PORT` (and `replay`): the run served live to Foxglove over its WebSocket protocol.

A tap on the run's bus derives, as the recorder does for the MCAP log and with the same builders
(`logs.foxglove`), the protobuf Foxglove messages of the log's `/viz/…` channels and serves them through
`foxglove-sdk`'s WebSocket server: each body's `foxglove.PoseInFrame` (`/viz/<body>/pose`) and the bodies'
`foxglove.FrameTransforms` (`/viz/tf`) from one tracker frame in ten; with each plan a `foxglove.SceneUpdate`
(`/viz/scene`: walls, obstacles, the planned path, the part's outline in its frame, each robot's disk in its
own); events as `foxglove.Log` (`/viz/log`). Foxglove's 3D panel shows the run as it happens ("Open
connection", `ws://HOST:PORT`). The server listens on loopback unless told otherwise; a non-loopback address
gives read access to the cell and follows the bus's rule (refused without `--insecure`).
"""

from __future__ import annotations

import json
import threading
from typing import Any

from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap_protobuf.schema import build_file_descriptor_set

from logs import foxglove as viz
from messages.codec import MessageError, decode
from messages.control import Event
from messages.keys import CellKeys
from messages.runtime import Plan
from messages.scenario import Scenario
from tandem.run.log import scene_builder

VIZ_EVERY = 10
"""Poses from one tracker frame in this many (10 Hz of a 100 Hz tracker), as in the log."""
SCENE_EVERY = 20
"""The scene again every this many viz frames (2 s): a viewer that connects after the plan still gets it."""


def parse_address(text: str) -> tuple[str, int]:
    """`PORT` or `HOST:PORT` → (host, port); the host defaults to loopback.

    Raises:
        ValueError: not a port in 0…65535, or an empty host.
    """
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = "127.0.0.1", text
    if not host:
        msg = f"--foxglove {text!r}: give PORT or HOST:PORT"
        raise ValueError(msg)
    try:
        number = int(port)
    except ValueError as err:
        msg = f"--foxglove {text!r}: the port must be a number"
        raise ValueError(msg) from err
    if not 0 <= number <= 65535:
        msg = f"--foxglove {text!r}: the port must be 0…65535"
        raise ValueError(msg)
    return host, number


class FoxgloveTap:
    """The live server and the channels it serves, fed from the cell's keys."""

    def __init__(self, host: str, port: int, scenario: Scenario) -> None:
        """Start the WebSocket server on `host:port` (port 0: a free one, see `port`)."""
        import foxglove

        self._fg = foxglove
        self.context = foxglove.Context()
        self.server = foxglove.start_server(name=f"tandem {scenario.name}", host=host, port=port, context=self.context)
        self.host, self.port = host, self.server.port
        self._scene = scene_builder(scenario)
        self._bodies = viz.BodyViz()
        self._channels: dict[str, Any] = {}
        self._lock = threading.Lock()
        self._frames_to_viz = 1
        self._last_scene: tuple[bytes, int] | None = None
        self._viz_frames = 0
        self.logged = 0

    def attach(self, bus: Any, keys: CellKeys | None) -> None:
        """Subscribe to the cell's tracker frames, plans and events (`bus`: a `tandem.bus.session.Bus`; `keys`
        None: of any cell, as a replay re-publishes whichever cell it recorded)."""
        root = keys.root if keys is not None else "tandem/*"
        bus.subscribe_raw(f"{root}/tracker/frame", self._on_frame)
        bus.subscribe_raw(f"{root}/plan", self._on_plan)
        bus.subscribe_raw(f"{root}/events/*", self._on_event)

    def _channel(self, topic: str, cls: type[Any]) -> Any:
        channel = self._channels.get(topic)
        if channel is None:
            schema = self._fg.Schema(
                name=cls.DESCRIPTOR.full_name,
                encoding="protobuf",
                data=build_file_descriptor_set(cls).SerializeToString(),
            )
            channel = self._fg.Channel(topic, message_encoding="protobuf", schema=schema, context=self.context)
            self._channels[topic] = channel
        return channel

    def _log(self, topic: str, cls: type[Any], data: bytes, t_ns: int) -> None:
        with self._lock:
            self._channel(topic, cls).log(data, log_time=t_ns)
            self.logged += 1

    def _on_frame(self, sample: Any) -> None:
        with self._lock:
            self._frames_to_viz -= 1
            if self._frames_to_viz:
                return
            self._frames_to_viz = VIZ_EVERY
        try:
            t_ns, bodies = viz.frame_bodies(json.loads(sample.payload.to_bytes()))
        except (ValueError, KeyError, TypeError):
            return  # the recorder counts what is malformed; the viewer skips it
        poses, transforms = self._bodies.encode(t_ns, bodies)
        for name, data in poses:
            self._log(f"/viz/{name}/pose", PoseInFrame, data, t_ns)
        self._log("/viz/tf", FrameTransforms, transforms, t_ns)
        self._viz_frames += 1
        scene = self._last_scene
        if scene is not None and self._viz_frames % SCENE_EVERY == 0:
            self._log("/viz/scene", SceneUpdate, scene[0], t_ns)

    def _on_plan(self, sample: Any) -> None:
        try:
            plan = decode(Plan, sample.payload.to_bytes())
        except MessageError:
            return
        data = self._scene(plan).SerializeToString()
        self._last_scene = (data, plan.t_ns)
        self._log("/viz/scene", SceneUpdate, data, plan.t_ns)

    def _on_event(self, sample: Any) -> None:
        try:
            event = decode(Event, sample.payload.to_bytes())
        except MessageError:
            return
        self._log("/viz/log", Log, viz.log(event).SerializeToString(), event.t_ns)

    def close(self) -> None:
        """Stop the server (its clients are disconnected)."""
        self.server.stop()
