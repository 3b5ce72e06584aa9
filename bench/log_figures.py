"""Run-log figures: recorder throughput against a bare MCAP writer, and `replay --check` speed.

Recorder: the bus messages of a real recorded sim run (tracker frames, commands, serial traffic, status,
events …, in their order and with their log times) go through `Recorder.record` (type lookup, JSON Schema
channels, plus the Foxglove protobuf poses, transforms and logs it derives) and through a bare
`mcap.Writer.add_message` with one channel per key, both with the recorder's compression (zstd) and chunk size;
`recorder_ratio` is ours over the bare writer's msg/s. `recorder_overhead_ratio` keeps the recorder's own
cost in view now that its writes are cheaper than the stock ones: the time of its writer alone (`FastWriter`)
writing exactly what the recorder wrote (its schemas, channels and every message, the derived viz ones included,
in its order) over the recorder's time, 1 = no overhead. Best of seven each, interleaved. Replay: a real sim run
of the tiny task is recorded, then re-executed; speed = recorded cell-clock seconds per wall second of `check`.
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap.writer import Writer

from logs.mcap_fast_writer import FastWriter
from logs.recorder import CHUNK_SIZE, COMPRESSION, Recorder
from logs.replay import check, load_run

REPO = Path(__file__).resolve().parents[1]
TINY = REPO / "tests" / "data" / "tiny_task.toml"


Recorded = list[tuple[str, int, bytes]]
# What a recorder wrote: schemas (name, encoding, data) and channels (topic, message encoding, schema id) in id
# order, then its messages (channel id, log time, data, publish time) in file order.
Written = tuple[list[tuple[str, str, bytes]], list[tuple[str, str, int]], list[tuple[int, int, bytes, int]]]


def _bare(path: Path, messages: Recorded) -> float:
    started = time.perf_counter()
    with path.open("wb") as f:
        # The recorder's chunk settings: the writer's default 1 MiB chunks are cheaper to build than its 4 MiB
        # ones, which made the ratio partly a comparison of chunk sizes.
        w = Writer(f, compression=COMPRESSION, chunk_size=CHUNK_SIZE)
        w.start()
        sid = w.register_schema("tandem", "jsonschema", b"{}")
        channels: dict[str, int] = {}
        for key, t, p in messages:
            cid = channels.get(key)
            if cid is None:
                cid = channels[key] = w.register_channel(key, "json", sid)
            w.add_message(cid, t, p, t)
        w.finish()  # type: ignore[no-untyped-call]
    return time.perf_counter() - started


def _written(path: Path) -> Written:
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        schemas = [(s.name, s.encoding, s.data) for _, s in sorted(summary.schemas.items())]
        channels = [(c.topic, c.message_encoding, c.schema_id) for _, c in sorted(summary.channels.items())]
        messages = [
            (m.channel_id, m.log_time, m.data, m.publish_time) for _, _, m in reader.iter_messages(log_time_order=False)
        ]
    return schemas, channels, messages


def _writer_alone(path: Path, written: Written) -> float:
    schemas, channels, messages = written
    started = time.perf_counter()
    with path.open("wb") as f:
        w = FastWriter(f, compression=COMPRESSION, chunk_size=CHUNK_SIZE)
        w.start()
        for name, encoding, data in schemas:  # ids 1, 2 … in this order, as in the recorder's file
            w.register_schema(name, encoding, data)
        for topic, encoding, sid in channels:
            w.register_channel(topic, encoding, sid)
        add = w.add_message
        for cid, t, data, pub in messages:
            add(cid, t, data, pub)
        w.finish()  # type: ignore[no-untyped-call]
    return time.perf_counter() - started


def _recorder(path: Path, messages: Recorded) -> float:
    started = time.perf_counter()
    rec = Recorder(path, {"bench": True})
    for key, t, p in messages:
        rec.record(key, p, log_ns=t)
    rec.close()
    return time.perf_counter() - started


def recorder_ratio(messages: Recorded) -> dict[str, float]:
    """Messages/s of the recorder and the bare writer on the same bus messages, ours over the bare one; and the
    recorder against its writer alone on what the recorder wrote (`recorder_overhead_ratio`, 1 = no overhead)."""
    bare = ours = alone = math.inf
    written: Written | None = None
    with tempfile.TemporaryDirectory() as d:
        for k in range(7):  # best of seven: this machine's host takes its CPUs away for up to 100 ms at a time
            bare = min(bare, _bare(Path(d) / f"bare{k}.mcap", messages))
            ours = min(ours, _recorder(Path(d) / f"ours{k}.mcap", messages))
            if written is None:
                written = _written(Path(d) / f"ours{k}.mcap")
            alone = min(alone, _writer_alone(Path(d) / f"alone{k}.mcap", written))
    assert written is not None
    n = len(messages)
    return {
        "recorder_msgs_per_s": n / ours,
        "bare_writer_msgs_per_s": n / bare,
        "recorder_ratio": bare / ours,
        "recorder_bus_msgs": float(n),
        "recorder_written_msgs": float(len(written[2])),
        "fast_writer_msgs_per_s": len(written[2]) / alone,
        "recorder_overhead_ratio": alone / ours,
    }


def recorded_run(path: Path) -> None:
    """Record a real sim run of the tiny task to `path`."""
    from tandem.config.scenario_file import load_scenario
    from tandem.run.log import open_recorder
    from tandem.run.sim import run_sim
    from tandem.task.model import prepare_task

    scenario = load_scenario(TINY)
    model = prepare_task(scenario, 0)
    rec = open_recorder(path, scenario, 0, "sim", 4.0, ["bench"])
    try:
        run_sim(scenario, TINY, [], model, 0, 4.0, "benchlog", recorder=rec)
    finally:
        rec.close()


def bus_messages(path: Path) -> Recorded:
    """(key, log time, payload) of every bus message of a log, in log order."""
    from logs.replay import log_messages

    return sorted(((k, t, p) for k, t, p in log_messages(path) if k.startswith("tandem/")), key=lambda m: m[1])


def replay_speed(path: Path) -> dict[str, float]:
    """Recorded seconds re-executed per wall second."""
    run = load_run(path)
    best = None
    for _ in range(3):
        result = check(run)
        best = result if best is None or result.wall_s < best.wall_s else best
    assert best is not None
    if best.diverged:
        msg = f"replay --check diverged on a sim run: {best.to_json()}"
        raise RuntimeError(msg)
    return {"replay_speed_x": best.recorded_s / best.wall_s, "replay_ticks": float(best.ticks)}


def run() -> dict[str, Any]:
    """The log figures for `make bench`."""
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "run.mcap"
        recorded_run(path)
        messages = bus_messages(path)
        r = recorder_ratio(messages)
        s = replay_speed(path)
    out["recorder_ratio"] = round(r["recorder_ratio"], 3)
    out["recorder_msgs_per_s"] = round(r["recorder_msgs_per_s"])
    out["bare_writer_msgs_per_s"] = round(r["bare_writer_msgs_per_s"])
    out["recorder_overhead_ratio"] = round(r["recorder_overhead_ratio"], 3)
    out["fast_writer_msgs_per_s"] = round(r["fast_writer_msgs_per_s"])
    out["replay_speed_x"] = round(s["replay_speed_x"], 1)
    print(
        f"logs: on {int(r['recorder_bus_msgs'])} bus messages, recorder {out['recorder_msgs_per_s']} msg/s vs bare "
        f"mcap writer {out['bare_writer_msgs_per_s']} msg/s (ratio {out['recorder_ratio']}); on the "
        f"{int(r['recorder_written_msgs'])} messages the recorder wrote, its writer alone "
        f"{out['fast_writer_msgs_per_s']} msg/s (overhead ratio {out['recorder_overhead_ratio']}); "
        f"replay --check {out['replay_speed_x']}x real time over {int(s['replay_ticks'])} ticks"
    )
    return out


if __name__ == "__main__":
    import json

    print(json.dumps(run()))
