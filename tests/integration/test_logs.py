"""Run logs end to end: a recorded sim run read back, re-executed, altered, and a killed recorder recovered."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from logs.reader import scan_log
from logs.replay import check, load_run, log_messages, republish
from tandem.bus.session import client, router
from tandem.cli.main import main
from tandem.run.host import RunSummary
from tests.integration.conftest import FLOOD
from tests.integration.waiting import wait_for


def test_the_recorded_run_reads_back_with_the_mcap_reader(recorded: tuple[RunSummary, Path]) -> None:
    summary, path = recorded
    assert summary.log == str(path)
    with path.open("rb") as f:
        reader = make_reader(f)
        s = reader.get_summary()
        assert s is not None
        assert s.statistics is not None
        # The run also got three malformed tracker frames (conftest), kept as they came: the two that name no
        # type on a channel of their own schema (`tandem.Unknown`) beside the frames' channel of the same topic.
        ours = {i: c for i, c in s.channels.items() if s.schemas[c.schema_id].name != "tandem.Unknown"}
        junk = [i for i in s.channels if i not in ours]
        assert [s.channels[i].topic for i in junk] == ["tandem/logs/tracker/frame"]
        assert s.statistics.channel_message_counts[junk[0]] == 2
        topics = {c.topic: (s.schemas[c.schema_id].name, c.message_encoding) for c in ours.values()}
        counts = {c.topic: s.statistics.channel_message_counts[i] for i, c in ours.items()}
        manifest = {m.name: m.metadata for m in reader.iter_metadata()}["manifest"]
    assert topics["tandem/logs/tracker/frame"] == ("tandem.TrackerFrame", "json")
    assert topics["tandem/logs/robot/r1/cmd"] == ("tandem.WheelCommand", "json")
    assert topics["tandem/logs/robot/r1/serial"] == ("tandem.SerialTraffic", "json")
    assert topics["/viz/part/pose"] == ("foxglove.PoseInFrame", "protobuf")
    assert topics["/viz/scene"] == ("foxglove.SceneUpdate", "protobuf")
    # 100 Hz tracker over the cell time of the task, every frame logged (publishers block, never drop).
    assert counts["tandem/logs/tracker/frame"] >= 0.95 * summary.sim_time_s * 100
    # One frame in ten is drawn; the malformed frame filed with the frames draws nothing if its turn came.
    drawn = -(-counts["tandem/logs/tracker/frame"] // 10)
    assert counts["/viz/part/pose"] in (drawn - 1, drawn)
    assert counts["tandem/logs/plan"] == 1
    assert topics["tandem/logs/sim/contacts"] == ("tandem.ContactForces", "json")
    assert counts["tandem/logs/sim/contacts"] >= 0.95 * summary.sim_time_s * 25  # one per control period
    assert json.loads(manifest["scenario"])["name"] == "assembly_tiny"
    assert json.loads(manifest["seed"]) == 0
    assert json.loads(manifest["git_revision"]) != ""


def test_each_daemon_reports_its_own_loop_timing(recorded: tuple[RunSummary, Path]) -> None:
    _, path = recorded
    last: dict[str, dict[str, float]] = {}
    ticks = {"r1": 0, "r2": 0}
    for key, _t, payload in log_messages(path):
        raw = json.loads(payload) if key.startswith("tandem/logs/robot/") else {}
        if raw.get("type") == "BaseStatus":
            last[raw["robot"]] = raw
        elif raw.get("type") == "WheelCommand" and raw["tick"]:
            ticks[raw["robot"]] += 1
    for rid, status in last.items():
        # Every tick is timed; the last status (2 Hz) misses at most the final half second of them.
        assert 0.9 * ticks[rid] <= status["loop_ticks"] <= ticks[rid]
        assert 0.0 < status["loop_p50_ms"] <= status["loop_p99_ms"] <= status["loop_max_ms"]
        assert status["loop_p50_ms"] < 10.0  # a tick's own work is well inside a control period
    assert set(last) == {"r1", "r2"}
    # `tandem logs info` reports the same figures from the same last statuses.
    loops = scan_log(path).control_loop()
    assert {rid: loop["p99_ms"] for rid, loop in loops.items()} == {rid: s["loop_p99_ms"] for rid, s in last.items()}
    assert {rid: loop["ticks"] for rid, loop in loops.items()} == {rid: s["loop_ticks"] for rid, s in last.items()}


def test_replay_check_reproduces_every_command_of_a_sim_run(recorded: tuple[RunSummary, Path]) -> None:
    _, path = recorded
    result = check(load_run(path))
    assert result.ticks > 500
    assert result.diverged == 0
    assert result.missing_inputs == 0
    assert main(["replay", str(path), "--check", "--json"]) == 0


def _altered(src: Path, dst: Path) -> int:
    """Copy `src` with one moving tick command changed by 1 mm/s; returns its frame_seq."""
    changed = -1
    with src.open("rb") as f, dst.open("wb") as out:
        reader = make_reader(f)
        w = Writer(out)
        w.start()
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in reader.iter_messages():
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                sid = schemas.get(schema.id, 0) if schema is not None else 0
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding, sid)
            data = message.data
            if changed < 0 and channel.topic.endswith("/r1/cmd"):
                obj = json.loads(data)
                if obj["tick"] and obj["left_m_s"] > 0.02:
                    obj["left_m_s"] = round(obj["left_m_s"] + 0.001, 3)
                    changed = obj["frame_seq"]
                    data = json.dumps(obj).encode()
            w.add_message(channels[channel.id], message.log_time, data, message.publish_time)
        for m in reader.iter_metadata():
            w.add_metadata(m.name, m.metadata)
        w.finish()  # type: ignore[no-untyped-call]
    return changed


def test_replay_check_finds_an_altered_command(
    recorded: tuple[RunSummary, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _, path = recorded
    seq = _altered(path, tmp_path / "altered.mcap")
    assert seq >= 0
    assert main(["replay", str(tmp_path / "altered.mcap"), "--check", "--json"]) == 1
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["diverged"] == 1
    assert out["first_divergence"]["robot"] == "r1"
    assert out["first_divergence"]["frame_seq"] == seq


RECORD_FOREVER = """
import sys, time
from pathlib import Path
from logs.recorder import Recorder
from messages.codec import encode
from messages.tracker import BodyPose, TrackerFrame
rec = Recorder(Path(sys.argv[1]), {"purpose": "crash test"}, flush_period_s=0.2)
k = 0
while True:
    rec.record("tandem/crash/tracker/frame", encode(TrackerFrame(k, k, (BodyPose("part", 0.0, 0.0, 0.0),))))
    k += 1
    if k % 100 == 0:
        print(k, flush=True)
    time.sleep(0.001)
"""


def test_a_sigkilled_recorders_file_is_read_and_recovered(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", RECORD_FOREVER, str(path)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    written = 0
    deadline = time.monotonic() + 30
    while written < 1500 and time.monotonic() < deadline:
        written = int(proc.stdout.readline())
    time.sleep(0.5)  # at least two chunk closes after `written` messages were queued
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    # The plain reader cannot read it (no summary, a record cut short): this is what `recover` is for.
    with pytest.raises(Exception), path.open("rb") as f:  # noqa: B017, PT011  (the reader's exception type varies)
        list(make_reader(f).iter_messages())
    scan = scan_log(path)
    assert not scan.complete
    assert scan.messages >= written
    assert main(["logs", "info", str(path), "--json"]) == 0
    assert main(["logs", "recover", str(path), str(tmp_path / "fixed.mcap")]) == 0
    with (tmp_path / "fixed.mcap").open("rb") as f:
        reader = make_reader(f)
        s = reader.get_summary()
        assert s is not None
        assert s.statistics is not None
        assert s.statistics.message_count == scan.messages
        assert sum(1 for _ in reader.iter_messages()) == scan.messages


def test_replay_republishes_every_bus_message_in_order(recorded: tuple[RunSummary, Path]) -> None:
    _, path = recorded
    expected = [
        (k, p)
        for k, _t, p in sorted(log_messages(path), key=lambda m: m[1])
        if k.startswith("tandem/") and b'"Liveliness"' not in p[:40]
    ]
    got: list[tuple[str, bytes]] = []
    with router(block=True) as hub, client(hub.locators()) as listener:
        listener.subscribe_raw("tandem/logs/**", lambda s: got.append((str(s.key_expr), s.payload.to_bytes())))
        time.sleep(0.5)  # the subscription reaches the router
        started = time.monotonic()
        sent = republish(path, hub.publish_raw, rate=200.0)
        took = time.monotonic() - started
        assert wait_for(lambda: len(got) >= sent, timeout=10.0)
    assert sent == len(expected)
    assert got == expected
    recorded_s = (max(t for _k, t, _p in log_messages(path)) - min(t for _k, t, _p in log_messages(path))) / 1e9
    assert took >= 0.9 * recorded_s / 200.0  # paced, not dumped


def test_a_log_cut_anywhere_is_scanned_without_crashing(recorded: tuple[RunSummary, Path], tmp_path: Path) -> None:
    # Cuts fall inside chunks, message indexes and the summary: every one must end the scan cleanly.
    _, path = recorded
    data = path.read_bytes()
    whole = scan_log(path).messages
    previous = 0
    for fraction in (0.1, 0.3, 0.5, 0.7, 0.9, 0.97, 0.999):
        cut = tmp_path / f"cut{fraction}.mcap"
        cut.write_bytes(data[: int(fraction * len(data))])
        scan = scan_log(cut)
        assert not scan.complete
        assert previous <= scan.messages <= whole
        previous = scan.messages


def test_rejected_messages_are_counted_in_the_summary_and_the_log(recorded: tuple[RunSummary, Path]) -> None:
    """The recorded run got three malformed tracker frames: the coordinator and both daemons refused each."""
    summary, path = recorded
    assert summary.rejected["coordinator"] >= 3, summary.rejected
    assert summary.rejected["r1"] >= 3
    assert summary.rejected["r2"] >= 3
    assert summary.success  # refused, and nothing else happened
    scan = scan_log(path)
    assert scan.rejected() == summary.rejected
    assert scan.metadata["result"]["success"] is True


def test_an_insider_flooding_large_messages_grows_neither_the_log_nor_the_control_loop(
    recorded: tuple[RunSummary, Path],
) -> None:
    """Issue 25, limits per identity: during the recorded run `operator` sent 100 events of 64 KiB and `sim`
    100 tracker frames of 2 000 bodies (`conftest.flood`, 13 MB in all). Every reader refused them unread; the log
    kept none, and says so by reason and identity; the run succeeded, its daemons' loops within their period."""
    summary, path = recorded
    assert summary.success, summary.outcome
    assert summary.dropped["log_size"] == {"operator": FLOOD, "tracker": FLOOD}
    assert summary.deadman_stops == {"r1": 0, "r2": 0}
    for rid, loop in summary.control_loop.items():
        assert loop["p99_ms"] < loop["period_ms"], (rid, loop)
    # Each daemon refused the large frames unread (and the junk frames), counted in its status.
    assert all(summary.rejected[rid] >= FLOOD for rid in ("r1", "r2")), summary.rejected
    assert path.stat().st_size < 4 * 1024 * 1024  # the flood alone was 13 MB
    scan = scan_log(path)
    assert scan.metadata["recorder"]["dropped"]["size"] == {"operator": FLOOD, "tracker": FLOOD}
    assert scan.metadata["result"]["dropped"]["log_size"] == {"operator": FLOOD, "tracker": FLOOD}
    assert scan.to_json()["dropped"] == {"size": {"operator": FLOOD, "tracker": FLOOD}}
