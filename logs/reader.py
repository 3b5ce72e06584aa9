"""Reading run logs, complete or cut short: a scan that survives truncation, and recovery into a valid file.

A file whose recorder was killed has no summary or footer and ends inside a record; a damaged file has chunks
that do not decompress or regions that do not parse. `scan` walks the records (`logs.mcap_walk`), skips what is
damaged (counting it, with its offset) and stops at a cut, so everything in intact chunks is seen; `recover`
writes those records into a new, valid MCAP file.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Channel, DataEnd, Footer, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from logs.errors import NotMcapError
from logs.mcap_walk import WalkReport, walk
from messages.runtime import LOOP_FIELDS, loop_figures


@dataclass
class ChannelInfo:
    """One channel of a log.

    Attributes:
        topic: topic (the Zenoh key for our JSON channels).
        schema: schema name (`tandem.TrackerFrame`, `foxglove.PoseInFrame` …).
        encoding: message encoding (`json`, `protobuf`).
        messages: messages read.
    """

    topic: str
    schema: str
    encoding: str
    messages: int = 0


@dataclass
class LogScan:
    """What a scan of a log found.

    Attributes:
        path: the file.
        channels: by channel id.
        metadata: metadata records by name (values JSON-decoded where they are JSON).
        messages: messages read.
        start_ns, end_ns: first and last log time [ns].
        complete: the file ended with its footer (it was closed properly).
        stopped_at: why the scan stopped early ("" when complete).
        damaged: (offset, reason) of each damaged chunk or unreadable region skipped (the rest was read).
        last_status: each robot's last `BaseStatus` (its JSON object), for the control-loop figures.
        claims_refused: statuses left out of `last_status` because they named another robot than their key's, by
            the key's robot.
        malformed: what of the manifest, the result or a status has the wrong shape or type, named, and was
            left out of what the scan reports (`tandem logs info` names each and exits 2).
    """

    path: Path
    channels: dict[int, ChannelInfo] = field(default_factory=dict)
    metadata: dict[str, dict[str, Any]] = field(default_factory=dict)
    messages: int = 0
    start_ns: int = 0
    end_ns: int = 0
    complete: bool = False
    stopped_at: str = ""
    damaged: list[tuple[int, str]] = field(default_factory=list)
    last_status: dict[str, dict[str, Any]] = field(default_factory=dict)
    claims_refused: dict[str, int] = field(default_factory=dict)
    malformed: list[str] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        """Log-time span [s]."""
        return max(0, self.end_ns - self.start_ns) / 1e9

    def to_json(self) -> dict[str, Any]:
        """The `tandem logs info --json` object."""
        return {
            "path": str(self.path),
            "complete": self.complete,
            "stopped_at": self.stopped_at or None,
            "damaged_chunks": [{"offset": o, "reason": r} for o, r in self.damaged],
            "messages": self.messages,
            "duration_s": self.duration_s,
            "channels": [
                {"topic": c.topic, "schema": c.schema, "encoding": c.encoding, "messages": c.messages}
                for c in sorted(self.channels.values(), key=lambda c: c.topic)
            ],
            "metadata": self.metadata,
            "control_loop": self.control_loop(),
            "rejected": self.rejected(),
            "claims_refused": dict(sorted(self.claims_refused.items())),
            "dropped": self.dropped(),
            "malformed": self.malformed,
        }

    def dropped(self) -> dict[str, dict[str, int]]:
        """What the recorder did not keep, by reason and identity (`logs.admission`; {} in older logs)."""
        dropped = self.metadata.get("recorder", {}).get("dropped", {})
        if not isinstance(dropped, dict):
            return {}
        return {
            str(reason): {str(who): n for who, n in by.items() if _is_number(n)}
            for reason, by in dropped.items()
            if isinstance(by, dict)
        }

    def rejected(self) -> dict[str, int]:
        """What each process refused: from the run's result when the log has one, else each robot's last status."""
        result = self.metadata.get("result", {}).get("rejected")
        if isinstance(result, dict):
            return {str(k): int(v) for k, v in result.items() if isinstance(v, int)}
        return {
            rid: int(s["rejected"]) for rid, s in sorted(self.last_status.items()) if isinstance(s.get("rejected"), int)
        }

    def control_loop(self) -> dict[str, dict[str, float]]:
        """Each robot's loop timing from its last status (robots whose daemon predates it are left out)."""
        figures = {rid: loop_figures(status) for rid, status in sorted(self.last_status.items())}
        return {rid: f for rid, f in figures.items() if f}

    def scenario_name(self) -> str | None:
        """The resolved scenario's name from the manifest (None without one)."""
        scenario = self.metadata.get("manifest", {}).get("scenario")
        return scenario.get("name") if isinstance(scenario, dict) and isinstance(scenario.get("name"), str) else None


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _check_shapes(scan: LogScan) -> None:
    """Name and leave out what a reader of the scan would trip on: a manifest's scenario that is not a table, a
    result's `rejected` that is not counts, a status whose loop figures or counts are not numbers."""
    scenario = scan.metadata.get("manifest", {}).get("scenario")
    if scenario is not None and not isinstance(scenario, dict):
        scan.malformed.append(f"manifest.scenario: expected an object, found {type(scenario).__name__}")
        del scan.metadata["manifest"]["scenario"]
    result = scan.metadata.get("result", {})
    rejected = result.get("rejected")
    if rejected is not None and not (isinstance(rejected, dict) and all(_is_number(v) for v in rejected.values())):
        scan.malformed.append(f"result.rejected: expected an object of counts, found {json.dumps(rejected)[:80]}")
        del result["rejected"]
    for rid, status in list(scan.last_status.items()):
        bad = [k for k in (*LOOP_FIELDS, "rejected") if k in status and not _is_number(status[k])]
        if bad:
            found = json.dumps(status[bad[0]])[:40]
            scan.malformed.append(f"{rid}'s last status: {bad[0]} is not a number ({found}); its figures left out")
            del scan.last_status[rid]


def _keep_status(scan: LogScan, topic: str, data: bytes) -> None:
    try:
        status = json.loads(data)
    except (ValueError, RecursionError):
        return  # a mangled message stays counted; it just has no figures to give
    # Filed under the robot of its key (`…/robot/<id>/status`, only that daemon may publish there): a status that
    # names another robot is a daemon speaking for its partner, counted and left out.
    parts = topic.split("/")
    robot = parts[-2] if len(parts) >= 3 and parts[-3] == "robot" else None
    if not isinstance(status, dict) or robot is None:
        return
    if status.get("robot") != robot:
        scan.claims_refused[robot] = scan.claims_refused.get(robot, 0) + 1
        return
    scan.last_status[robot] = status


def _decoded(meta: dict[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in meta.items():
        try:
            out[k] = json.loads(v)
        except (ValueError, RecursionError):
            out[k] = v
    return out


def records(path: Path, scan: LogScan) -> Iterator[Any]:
    """Every readable record of `path`, in file order (damaged chunks skipped, `logs.mcap_walk`); `scan` is
    filled in as they go.

    Raises:
        NotMcapError: `path` is not an MCAP file.
        OSError: it cannot be read.
    """
    schemas: dict[int, str] = {}
    report = WalkReport()
    try:
        for record in walk(path, report):
            if isinstance(record, Schema):
                schemas[record.id] = record.name
            elif isinstance(record, Channel) and record.id not in scan.channels:
                name = schemas.get(record.schema_id, "")
                scan.channels[record.id] = ChannelInfo(record.topic, name, record.message_encoding)
            elif isinstance(record, Message):
                info = scan.channels.get(record.channel_id)
                if info is not None:
                    info.messages += 1
                    if info.schema == "tandem.BaseStatus":
                        _keep_status(scan, info.topic, record.data)
                if scan.messages == 0 or record.log_time < scan.start_ns:
                    scan.start_ns = record.log_time
                scan.end_ns = max(scan.end_ns, record.log_time)
                scan.messages += 1
            elif isinstance(record, Metadata):
                scan.metadata[record.name] = _decoded(record.metadata)
            elif isinstance(record, Footer):
                scan.complete = True
            yield record
    finally:
        scan.stopped_at = report.stopped_at
        scan.damaged = list(report.damaged)
        _check_shapes(scan)


def scan_log(path: Path) -> LogScan:
    """Read the whole file (or as much of it as is readable)."""
    scan = LogScan(path)
    for _ in records(path, scan):
        pass
    return scan


def recover(src: Path, dst: Path) -> LogScan:
    """Write every readable schema, channel, message and metadata record of `src` into a valid MCAP `dst`.

    Raises:
        FileExistsError: `dst` exists.
        NotMcapError: `src` is not an MCAP file (nothing is written).
        OSError: `src` cannot be read or `dst` written.
    """
    scan = LogScan(src)
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    check_mcap(src)
    with dst.open("xb") as out:
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile="", library="tandem logs recover")
        for record in records(src, scan):
            if isinstance(record, Schema) and record.id not in schema_ids:
                schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
            elif isinstance(record, Channel) and record.id not in channel_ids:
                channel_ids[record.id] = writer.register_channel(
                    record.topic, record.message_encoding, schema_ids.get(record.schema_id, 0), record.metadata
                )
            elif isinstance(record, Message) and record.channel_id in channel_ids:
                writer.add_message(
                    channel_ids[record.channel_id], record.log_time, record.data, record.publish_time, record.sequence
                )
            elif isinstance(record, Metadata):
                writer.add_metadata(record.name, record.metadata)
            elif isinstance(record, DataEnd):
                break
        writer.finish()  # type: ignore[no-untyped-call]
    return scan


def check_mcap(path: Path) -> None:
    """Raise `NotMcapError` unless `path` starts like an MCAP file (and `OSError` if it cannot be read)."""
    for _ in walk(path, WalkReport()):
        return


__all__ = ["ChannelInfo", "LogScan", "NotMcapError", "check_mcap", "records", "recover", "scan_log"]
