"""`tandem run --foxglove`: a real WebSocket client (the `websockets` library, speaking Foxglove's ws-protocol)
connects to a live sim run, subscribes, and decodes the SceneUpdate and FrameTransforms the run serves."""

from __future__ import annotations

import json
import re
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from tandem.cli.commands.run import foxglove_address
from tandem.errors import UsageError

REPO = Path(__file__).resolve().parents[2]
TINY = REPO / "tests" / "data" / "tiny_task.toml"

pytestmark = pytest.mark.slow


def _port_from(proc: subprocess.Popen[str], timeout_s: float, lines: list[str]) -> int:
    """The port of the `Foxglove: ws://127.0.0.1:PORT` line the run prints on stderr (read into `lines` by a
    thread, kept for the failure's message)."""

    def read() -> None:
        assert proc.stderr is not None
        lines.extend(proc.stderr)

    threading.Thread(target=read, daemon=True).start()
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for line in lines:
            found = re.search(r"Foxglove: ws://127\.0\.0\.1:(\d+)", line)
            if found:
                return int(found.group(1))
        time.sleep(0.1)
    raise AssertionError(f"no Foxglove address printed: {''.join(lines)[-2000:]}")


def test_a_websocket_client_decodes_the_scene_and_the_transforms_of_a_live_run() -> None:
    # At 4x the tiny task lasts about a minute of wall: time enough for a loaded host to connect and subscribe.
    cmd = [sys.executable, "-m", "tandem.cli", "run", str(TINY), "--cell", "foxglove", "--speed", "4", "--no-log"]
    proc = subprocess.Popen([*cmd, "--foxglove", "0"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    got: dict[str, Any] = {}
    lines: list[str] = []
    try:
        port = _port_from(proc, 90.0, lines)
        with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=10) as ws:  # type: ignore[list-item]
            channels: dict[int, dict[str, Any]] = {}
            subscribed: dict[int, str] = {}
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline and not {"/viz/scene", "/viz/tf"} <= set(got):
                try:
                    message = ws.recv(timeout=5.0)
                except ConnectionClosed as closed:
                    tail = "".join(lines)[-3000:]
                    msg = f"the server closed ({closed}); run exit {proc.poll()}, got {sorted(got)}; stderr:\n{tail}"
                    raise AssertionError(msg) from closed
                if isinstance(message, str):
                    op = json.loads(message)
                    if op.get("op") == "advertise":
                        for ch in op["channels"]:
                            channels[ch["id"]] = ch
                            if ch["topic"] in ("/viz/scene", "/viz/tf"):
                                sub = len(subscribed) + 1
                                subscribed[sub] = ch["topic"]
                                ws.send(
                                    json.dumps(
                                        {"op": "subscribe", "subscriptions": [{"id": sub, "channelId": ch["id"]}]}
                                    )
                                )
                    continue
                # Binary message data: opcode 1, subscription id (u32), log time (u64), the payload.
                opcode, sub, _log_time = struct.unpack_from("<BIQ", message)
                if opcode == 1 and sub in subscribed:
                    got.setdefault(subscribed[sub], bytes(message[13:]))
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=60)
    assert {ch["encoding"] for ch in channels.values() if ch["topic"].startswith("/viz/")} == {"protobuf"}
    schema_names = {ch["topic"]: ch["schemaName"] for ch in channels.values()}
    assert schema_names["/viz/scene"] == "foxglove.SceneUpdate"
    assert schema_names["/viz/tf"] == "foxglove.FrameTransforms"
    scene = SceneUpdate.FromString(got["/viz/scene"])
    ids = {e.id for e in scene.entities}
    assert {"workspace", "part_outline", "r1_disk", "r2_disk"} <= ids
    tf = FrameTransforms.FromString(got["/viz/tf"])
    assert {t.child_frame_id for t in tf.transforms} == {"part", "r1", "r2"}
    assert all(t.parent_frame_id == "world" for t in tf.transforms)


def test_a_view_off_loopback_needs_insecure() -> None:
    assert foxglove_address("8765", False) == ("127.0.0.1", 8765)
    assert foxglove_address("0.0.0.0:8765", True) == ("0.0.0.0", 8765)
    with pytest.raises(UsageError, match="read access to the cell"):
        foxglove_address("0.0.0.0:8765", False)
    with pytest.raises(UsageError, match="the port must be a number"):
        foxglove_address("host:http", False)
