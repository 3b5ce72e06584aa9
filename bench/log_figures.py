"""Run-log figures: recorder throughput against a bare MCAP writer, and `replay --check` speed.

Recorder: the bus messages of a real recorded sim run (tracker frames, commands, serial traffic, status,
events …, in their order and with their log times) go through `Recorder.record` (type lookup, JSON Schema
channels, plus the Foxglove protobuf poses, transforms and logs it derives) and through a bare
`mcap.Writer.add_message` with one channel per key, both with the recorder's compression (zstd) and chunk size;
best of seven each, interleaved. Replay: a real sim run of the tiny task is recorded, then re-executed; speed =
recorded cell-clock seconds per wall second of `check`.
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path
from typing import Any

from mcap.writer import Writer

from logs.recorder import CHUNK_SIZE, COMPRESSION, Recorder
from logs.replay import check, load_run

REPO = Path(__file__).resolve().parents[1]
TINY = REPO / "tests" / "data" / "tiny_task.toml"


Recorded = list[tuple[str, int, bytes]]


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


def _recorder(path: Path, messages: Recorded) -> float:
    started = time.perf_counter()
    rec = Recorder(path, {"bench": True})
    for key, t, p in messages:
        rec.record(key, p, log_ns=t)
    rec.close()
    return time.perf_counter() - started


def recorder_ratio(messages: Recorded) -> dict[str, float]:
    """Messages/s of both writers on the same messages, and ours over the bare one."""
    bare = ours = math.inf
    with tempfile.TemporaryDirectory() as d:
        for k in range(7):  # best of seven: this machine's host takes its CPUs away for up to 100 ms at a time
            bare = min(bare, _bare(Path(d) / f"bare{k}.mcap", messages))
            ours = min(ours, _recorder(Path(d) / f"ours{k}.mcap", messages))
    n = len(messages)
    return {"recorder_msgs_per_s": n / ours, "bare_writer_msgs_per_s": n / bare, "recorder_ratio": bare / ours}


def recorded_run(path: Path) -> None:
    """Record a real sim run of the tiny task to `path`."""
    from tandem.run_log import open_recorder
    from tandem.scenario_file import load_scenario
    from tandem.sim_run import run_sim
    from tandem.task_model import prepare_task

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
    out["replay_speed_x"] = round(s["replay_speed_x"], 1)
    print(
        f"logs: recorder {out['recorder_msgs_per_s']} msg/s vs bare mcap writer {out['bare_writer_msgs_per_s']} msg/s "
        f"(ratio {out['recorder_ratio']}); replay --check {out['replay_speed_x']}x real time "
        f"over {int(s['replay_ticks'])} ticks"
    )
    return out


if __name__ == "__main__":
    import json

    print(json.dumps(run()))
