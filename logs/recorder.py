"""The run recorder: every message on `tandem/<cell>/**` into one MCAP file, crash-safe to about a second.

Channels:
- one per Zenoh key, topic = the key, `json` messages with the message type's JSON Schema (`jsonschema`
  encoding, schema name `tandem.<Type>`), exactly the bytes that were on the bus;
- liveliness tokens on their keys as `tandem.Liveliness` JSON;
- visualization channels in protobuf Foxglove schemas (see `logs.foxglove`): `/viz/<body>/pose`, `/viz/tf`
  (from one tracker frame in ten), `/viz/scene`, `/viz/log`.

Log time is the recorder's wall clock when the sample arrived (ns since the UNIX epoch); publish time is the
sample's Zenoh timestamp when it has one, else the log time. Samples arrive on Zenoh's threads and are queued;
one writer thread drains the queue every 5 ms and closes the chunk (zstd) at least every `flush_period_s`, so
a killed run loses at most about that much. The file is mcap's stock writer's, written through
`logs.mcap_fast_writer.FastWriter` (a lean `add_message`, the stock one where that is not verified). The run
manifest (version, git revision, resolved scenario, seeds, planner settings) is MCAP metadata `manifest`, written
first; the plan is recorded as the `Plan` message on its key.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO, Any, Protocol, TypeVar

from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf.message import Message as ProtoMessage
from mcap.writer import CompressionType
from mcap_protobuf.schema import build_file_descriptor_set

from logs import foxglove
from logs.admission import Admission, RecorderLimits
from logs.mcap_fast_writer import FastWriter
from messages.codec import MessageError, Versioned, from_dict, json_schema
from messages.control import Event
from messages.keys import CellKeys
from messages.registry import MESSAGE_TYPES
from messages.runtime import Liveliness, Plan
from messages.tracker import TrackerFrame

_log = logging.getLogger(__name__)


class CellSubscriber(Protocol):
    """What the recorder needs of a bus session (`tandem.bus.session.Bus`; the shell owns the sessions)."""

    def subscribe_raw(self, key: str, callback: Callable[[Any], None]) -> None:
        """Every sample on `key`."""
        ...

    def watch_liveliness(self, key: str, callback: Callable[[str, bool], None]) -> None:
        """Tokens matching `key` appearing (True) and vanishing (False)."""
        ...


POLL_S = 0.005  # the writer's sleep when it has drained everything [s]
BATCH = 512  # messages the writer drains between two looks at the clock (≈ 2 ms of writing)
CHUNK_SIZE = 4 * 1024 * 1024  # a chunk is closed at this size [B] or every `flush_period_s`, whichever is first
COMPRESSION = CompressionType.ZSTD  # of every chunk
_M = TypeVar("_M", bound=Versioned)
PROFILE = ""  # our own JSON channels plus Foxglove's protobuf ones: no single MCAP profile fits


def _type_prefix(payload: bytes) -> str:
    """The `type` our encoder writes first, from the payload's first bytes only ("" for anything else): cheap
    enough for Zenoh's threads, where no payload is parsed."""
    if payload.startswith(b'{"type":"'):
        end = payload.find(b'"', 9, 64)
        if end > 0:
            return payload[9:end].decode("ascii", "replace")
    return ""


def _sniff_type(payload: bytes) -> str:
    """The `type` of a message: `_type_prefix`'s when our encoder wrote it, else parsed (once per key and type)."""
    prefix = _type_prefix(payload)
    if prefix:
        return prefix
    try:
        raw = json.loads(payload)
    except (ValueError, RecursionError):  # garbage, or arrays nested past the parser's stack
        return ""
    return str(raw.get("type", "")) if isinstance(raw, dict) else ""


class _Channel:
    """A channel the writer sends to: its id and message count, and for a bus channel how to route and derive.

    `prefix` is how its messages begin: a key carries one type, so comparing a payload's first bytes with those
    of the key's last channel is all the routing almost every message needs. `derive` writes the viz messages
    of one of its messages (`None` for most types).
    """

    __slots__ = ("cid", "count", "derive", "prefix", "topic")

    def __init__(
        self, topic: str, cid: int, prefix: bytes = b"", derive: Callable[[int, bytes], None] | None = None
    ) -> None:
        self.topic = topic
        self.cid = cid
        self.prefix = prefix
        self.derive = derive
        self.count = 0


class Recorder:
    """Subscribes to a cell and writes everything to an MCAP file until `close()`."""

    def __init__(
        self,
        path: Path,
        manifest: Mapping[str, Any],
        scene: Callable[[Plan], ProtoMessage] | None = None,
        flush_period_s: float = 1.0,
        clock_ns: Callable[[], int] = time.time_ns,
        viz_every: int = 10,
        limits: RecorderLimits | None = None,
        monotonic_s: Callable[[], float] = time.monotonic,
    ) -> None:
        """Open `path` (refusing to overwrite) and write the manifest.

        Args:
            path: the MCAP file to create (parents are created).
            manifest: JSON-able run facts, written as metadata `manifest` (one JSON value per key).
            scene: builds the `/viz/scene` message when the plan arrives (workspace, path, part outline).
            flush_period_s: longest time between chunk closes [s].
            clock_ns: wall clock for log times [ns since the UNIX epoch].
            viz_every: visualization poses from one tracker frame in this many.
            limits: what the log keeps of each identity (`logs.admission`; the defaults keep every honest run).
            monotonic_s: the clock of the rate limits [s].

        Raises:
            FileExistsError: `path` exists.
        """
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._file: IO[bytes] = path.open("xb")
        # The stock writer's file, written through a lean add_message (the stock one was most of our time).
        self._writer = FastWriter(self._file, compression=COMPRESSION, chunk_size=CHUNK_SIZE)
        self._writer.start(profile=PROFILE, library="tandem")
        self._writer.add_metadata("manifest", {k: json.dumps(v, sort_keys=True) for k, v in manifest.items()})
        self._writer.flush()  # type: ignore[no-untyped-call]
        self._scene = scene
        self._flush_ns = round(flush_period_s * 1e9)
        self._viz_every = max(1, viz_every)
        self._frames_to_viz = 1  # tracker frames until the next one converted for the viewers (the first is)
        self._clock = clock_ns
        # Appending to a deque is atomic and wakes nobody; the writer drains it every `POLL_S`. A queue that woke
        # the writer for every sample cost a thread switch per message (a third of the recorder's throughput).
        self._pending: deque[tuple[int, int, str, bytes]] = deque()
        self._stopping = threading.Event()
        self._channels: dict[tuple[str, str], int] = {}
        self._schemas: dict[str, int] = {}
        # Every channel the writer sends to, in the order they were registered (for `counts`); bus channels by
        # (key, type name), the last one of each key by key, viz channels by topic.
        self._sent: list[_Channel] = []
        self._routes: dict[tuple[str, str], _Channel] = {}
        self._by_key: dict[str, _Channel] = {}
        self._viz_channels: dict[str, _Channel] = {}
        self._pose_channels: dict[str, _Channel] = {}
        self._bodies = foxglove.BodyViz()
        self.undecodable = 0
        self.admission = Admission(limits)
        self._keys: CellKeys | None = None
        self._monotonic = monotonic_s
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()
        self._closed = False

    @property
    def counts(self) -> Counter[str]:
        """Messages written so far, by topic (the key for bus messages, of whatever type)."""
        counts: Counter[str] = Counter()
        for channel in list(self._sent):
            counts[channel.topic] += channel.count
        return counts

    # -- inputs (any thread) -----------------------------------------------------------------------------

    def attach(self, bus: CellSubscriber, keys: CellKeys) -> None:
        """Record everything of the cell: messages and liveliness tokens."""
        self._keys = keys
        bus.subscribe_raw(keys.all, self._on_sample)
        bus.watch_liveliness(keys.all, self._on_token)

    def _on_sample(self, sample: Any) -> None:
        now = self._clock()
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        identity = self._keys.writer_of(key) if self._keys is not None else "?"
        if not self.admission.admit(
            key, identity, _type_prefix(payload), len(payload), self._monotonic(), len(self._pending)
        ):
            return
        ts = sample.timestamp
        published = round(ts.get_time().timestamp() * 1e9) if ts is not None else now
        self._pending.append((now, published, key, payload))

    def dropped(self) -> dict[str, dict[str, int]]:
        """What the log did not keep, by reason and by the identity of its key (`logs.admission`)."""
        return self.admission.report()

    def _on_token(self, key: str, alive: bool) -> None:
        now = self._clock()
        body = json.dumps({"type": "Liveliness", "version": Liveliness.VERSION, "key": key, "alive": alive})
        self._pending.append((now, now, key, body.encode()))

    def record(self, key: str, payload: bytes, log_ns: int | None = None) -> None:
        """Record one message directly (what the bus would have delivered)."""
        now = self._clock() if log_ns is None else log_ns
        self._pending.append((now, now, key, payload))

    # -- the writer thread -------------------------------------------------------------------------------

    def _run(self) -> None:
        last_flush = time.monotonic_ns()
        pending = self._pending
        while True:
            stopping = self._stopping.is_set()  # read before draining: whatever came before close() is written
            while pending:
                self._drain(min(len(pending), BATCH))
                if time.monotonic_ns() - last_flush >= self._flush_ns:
                    break
            if time.monotonic_ns() - last_flush >= self._flush_ns:
                self._writer.flush()  # type: ignore[no-untyped-call]
                self._file.flush()
                last_flush = time.monotonic_ns()
            if stopping and not pending:
                break
            if not pending:
                self._stopping.wait(POLL_S)

    def _drain(self, n: int) -> None:
        """Write the `n` oldest queued messages and what they derive."""
        # The per-message path is a dict lookup, a prefix check and the write: everything else (sniffing the
        # type, registering the channel) happens once per key and type, in `_route`.
        popleft = self._pending.popleft
        by_key = self._by_key
        add = self._writer.add_message
        for _ in range(n):
            log_ns, publish_ns, key, payload = popleft()
            try:
                channel = by_key.get(key)
                if channel is None or not payload.startswith(channel.prefix):
                    channel = self._route(key, payload)
                add(channel.cid, log_ns, payload, publish_ns)
                channel.count += 1
                if channel.derive is not None:
                    channel.derive(log_ns, payload)
            except Exception:  # one bad message must not end the recording
                _log.exception("recorder could not write a message")

    def _schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            sid = self._writer.register_schema(name=name, encoding=encoding, data=data)
            self._schemas[name] = sid
        return sid

    def _channel(
        self, topic: str, schema_name: str, encoding: str, data: Callable[[], bytes], message_encoding: str
    ) -> int:
        cid = self._channels.get((topic, schema_name))
        if cid is None:
            sid = self._schema(schema_name, encoding, data())
            cid = self._writer.register_channel(topic=topic, message_encoding=message_encoding, schema_id=sid)
            self._channels[(topic, schema_name)] = cid
        return cid

    def _route(self, key: str, payload: bytes) -> _Channel:
        """The channel of a message whose type is not its key's last one (or the key's first message)."""
        type_name = _sniff_type(payload)
        channel = self._routes.get((key, type_name))
        if channel is None:
            cls = MESSAGE_TYPES.get(type_name)
            if cls is None:
                # Not ours (or garbage a peer sent): kept as it was, for whoever investigates.
                cid = self._channel(key, "tandem.Unknown", "", lambda: b"", "json")
                channel = _Channel(key, cid, derive=self._undecodable)
            else:
                cid = self._channel(
                    key, f"tandem.{type_name}", "jsonschema", lambda: json.dumps(json_schema(cls)).encode(), "json"
                )
                derive = {TrackerFrame: self._frame_viz, Event: self._event_viz, Plan: self._plan_viz}.get(cls)
                channel = _Channel(key, cid, b'{"type":"' + type_name.encode() + b'"', derive)
            self._routes[(key, type_name)] = channel
            self._sent.append(channel)
        if channel.prefix:  # never for unknown types: an empty prefix would match any payload
            self._by_key[key] = channel
        return channel

    def _undecodable(self, log_ns: int, payload: bytes) -> None:
        self.undecodable += 1

    def _frame_viz(self, log_ns: int, payload: bytes) -> None:
        # Poses for the viewers from every `viz_every`-th frame (10 Hz of a 100 Hz tracker, whatever the sim
        # speed): a part moving ≤ 0.11 m/s moves 1 cm between them, and converting every frame would cost the
        # recorder most of its throughput. Every frame stays in its JSON channel.
        self._frames_to_viz -= 1
        if self._frames_to_viz:
            return
        self._frames_to_viz = self._viz_every
        try:
            t_ns, bodies = foxglove.frame_bodies(json.loads(payload))
            poses, transforms = self._bodies.encode(t_ns, bodies)
        except (KeyError, TypeError, ValueError, RecursionError):
            self.undecodable += 1
            return
        add = self._writer.add_message
        for name, pose in poses:
            channel = self._pose_channels.get(name)
            if channel is None:
                channel = self._pose_channels[name] = self._viz_channel(f"/viz/{name}/pose", PoseInFrame)
            add(channel.cid, log_ns, pose, log_ns)
            channel.count += 1
        self._viz("/viz/tf", FrameTransforms, transforms, log_ns)

    def _decoded(self, cls: type[_M], payload: bytes) -> _M | None:
        """`payload` as a `cls`, or None (counted as undecodable)."""
        try:
            return from_dict(cls, json.loads(payload))
        except (MessageError, ValueError, RecursionError):
            self.undecodable += 1
            return None

    def _event_viz(self, log_ns: int, payload: bytes) -> None:
        event = self._decoded(Event, payload)
        if event is not None:
            self._viz("/viz/log", Log, foxglove.log(event).SerializeToString(), log_ns)

    def _plan_viz(self, log_ns: int, payload: bytes) -> None:
        plan = self._decoded(Plan, payload)
        if plan is not None and self._scene is not None:
            self._viz("/viz/scene", SceneUpdate, self._scene(plan).SerializeToString(), log_ns)

    def _viz_channel(self, topic: str, cls: type[ProtoMessage]) -> _Channel:
        channel = self._viz_channels.get(topic)
        if channel is None:
            cid = self._channel(
                topic,
                cls.DESCRIPTOR.full_name,
                "protobuf",
                lambda: build_file_descriptor_set(cls).SerializeToString(),
                "protobuf",
            )
            channel = self._viz_channels[topic] = _Channel(topic, cid)
            self._sent.append(channel)
        return channel

    def _viz(self, topic: str, cls: type[ProtoMessage], data: bytes, log_ns: int) -> None:
        channel = self._viz_channel(topic, cls)
        self._writer.add_message(channel.cid, log_ns, data, log_ns)
        channel.count += 1

    def close(self, result: dict[str, Any] | None = None) -> None:
        """Write what is queued, then `result` (the run's summary, as metadata `result`), finish the file
        (summary, indexes) and close it. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stopping.set()
        self._thread.join(timeout=30.0)
        # What the admission dropped, whether or not the run got to its result.
        self._writer.add_metadata(
            "recorder",
            {"dropped": json.dumps(self.dropped(), sort_keys=True), "kept_bytes": str(self.admission.kept_bytes)},
        )
        if result is not None:
            self._writer.add_metadata("result", {k: json.dumps(v, sort_keys=True) for k, v in result.items()})
        self._writer.finish()  # type: ignore[no-untyped-call]
        self._file.close()
