"""A recorded sim run in Rerun: the `.rrd` export verifies, holds what the log holds, and survives a cut-short log."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
from collections import Counter
from pathlib import Path

import pytest
from mcap.reader import make_reader

from logs.reader import scan_log
from logs.replay import load_run
from logs.rerun_export import export, live
from messages.codec import from_dict
from messages.registry import MESSAGE_TYPES
from tandem.cli.commands import inspect
from tandem.errors import UsageError
from tandem.run.host import RunSummary
from tests.integration.conftest import JUNK_FRAMES

RERUN = Path(sys.executable).parent / "rerun"


@pytest.fixture(scope="module")
def run_log(recorded: tuple[RunSummary, Path]) -> Path:
    return recorded[1]


def _counts_by_schema(path: Path) -> Counter[str]:
    """Messages per schema name, read straight from the (complete) file."""
    counts: Counter[str] = Counter()
    with path.open("rb") as f:
        for schema, _channel, _message in make_reader(f).iter_messages():
            counts[schema.name if schema is not None else ""] += 1
    return counts


def _verify(rrd: Path) -> subprocess.CompletedProcess[str]:
    cmd = [str(RERUN), "rrd", "verify", str(rrd)]
    return subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=120)


def test_export_writes_an_rrd_that_rerun_verifies_with_every_frame_command_and_event(
    run_log: Path, tmp_path: Path
) -> None:
    rrd = tmp_path / "run.rrd"
    summary = export(run_log, rrd)
    verified = _verify(rrd)
    assert verified.returncode == 0, verified.stdout + verified.stderr
    direct = _counts_by_schema(run_log)
    assert summary.complete
    assert summary.undecodable == len(JUNK_FRAMES)  # the run's malformed frames, stepped over
    assert summary.frames == direct["tandem.TrackerFrame"] - 1 > 0  # one of them was filed with the frames
    assert summary.commands == direct["tandem.WheelCommand"] > 0
    assert summary.events == direct["tandem.Event"] > 0
    assert summary.counts["Plan"] == direct["tandem.Plan"] == 1
    assert summary.boxes_drawn >= 1, "every planned push of the tiny task has a predicted box"
    # Poses at most 25 Hz of cell time against the tracker's 100 Hz.
    assert summary.frames / 8 < summary.frames_drawn <= summary.frames / 4 + 1


def test_the_command_exports_next_to_the_log_and_reports_the_counts_as_json(
    run_log: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = argparse.Namespace(file=run_log, rrd=None, spawn=False, json=True)
    assert inspect.run(args) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    rrd = run_log.with_suffix(".rrd")
    assert out["rrd"] == str(rrd)
    assert rrd.is_file()
    direct = _counts_by_schema(run_log)
    assert (out["frames"], out["commands"], out["events"]) == (
        direct["tandem.TrackerFrame"] - 1,
        direct["tandem.WheelCommand"],
        direct["tandem.Event"],
    )


def test_a_log_cut_at_60_percent_still_exports_what_it_holds(run_log: Path, tmp_path: Path) -> None:
    data = run_log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(0.6 * len(data))])
    rrd = tmp_path / "cut.rrd"
    summary = export(cut, rrd)
    verified = _verify(rrd)
    assert verified.returncode == 0, verified.stdout + verified.stderr
    assert not summary.complete
    assert summary.stopped_at
    scan = scan_log(cut)
    by_schema: Counter[str] = Counter()
    for c in scan.channels.values():
        by_schema[c.schema] += c.messages
    # The junk frames came 1 s into a 30 s run: within the first 60 %, one of them filed with the frames.
    frames = by_schema["tandem.TrackerFrame"] - 1
    assert 0 < summary.frames == frames < _counts_by_schema(run_log)["tandem.TrackerFrame"]
    assert summary.commands == by_schema["tandem.WheelCommand"]
    assert summary.events == by_schema["tandem.Event"]


def test_a_live_sink_fed_from_two_threads_writes_a_verified_rrd(run_log: Path, tmp_path: Path) -> None:
    scenario = load_run(run_log).scenario
    messages: list[object] = []
    junk = 0
    with run_log.open("rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            if channel.topic.startswith("tandem/"):
                try:
                    raw = json.loads(message.data)
                    messages.append(from_dict(MESSAGE_TYPES[raw["type"]], raw))
                except (ValueError, RecursionError, KeyError):
                    junk += 1
    assert junk == len(JUNK_FRAMES)
    rrd = tmp_path / "live.rrd"
    sink = live(rrd, scenario)

    def feed(part: list[object]) -> None:
        for m in part:
            sink.on_message(m)

    threads = [threading.Thread(target=feed, args=(messages[k::2],)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    sink.close()
    sink.on_message(messages[0])  # after close: ignored, no error
    verified = _verify(rrd)
    assert verified.returncode == 0, verified.stdout + verified.stderr
    assert sum(sink.counts.values()) == len(messages)
    assert sink.counts["WheelCommand"] == _counts_by_schema(run_log)["tandem.WheelCommand"]


def test_a_missing_file_is_a_usage_error(tmp_path: Path) -> None:
    args = argparse.Namespace(file=tmp_path / "nope.mcap", rrd=None, spawn=False, json=False)
    with pytest.raises(UsageError, match="no such file"):
        inspect.run(args)
