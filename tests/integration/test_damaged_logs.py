"""Damaged logs: a flipped byte, a zeroed region or a bad record length loses only the chunk it hits.

Logs are written with small chunks (many of them) by the mcap writer the recorder uses; each is then damaged
the way a disk or a copy damages files, and `tandem logs info`, `logs recover`, `replay --check` and the reader
must go on past the damage, count it and name its offset.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.records import Message
from mcap.writer import CompressionType, IndexType, Writer

from logs.errors import NotMcapError
from logs.mcap_walk import MAGIC, WalkReport, walk
from logs.reader import recover, scan_log
from tandem.cli.main import main

MESSAGES = 600


def _write(path: Path, summary: bool = True) -> list[int]:
    """A log of MESSAGES JSON messages on 3 channels in about a dozen zstd chunks; each chunk record's offset."""
    with path.open("wb") as f:
        w = Writer(
            f,
            chunk_size=4000,
            compression=CompressionType.ZSTD,
            use_chunking=True,
            use_summary_offsets=summary,
            index_types=IndexType.ALL if summary else IndexType.NONE,
            use_statistics=summary,
            repeat_channels=summary,
            repeat_schemas=summary,
        )
        w.start(profile="", library="test")
        schema = w.register_schema("tandem.Thing", "jsonschema", b"{}")
        channels = [w.register_channel(f"tandem/t/{k}", "json", schema) for k in ("a", "b", "c")]
        for i in range(MESSAGES):
            data = json.dumps({"i": i, "pad": "x" * 40 + str(i * 7919 % 1000)}).encode()
            w.add_message(channels[i % 3], i * 1_000_000, data, i * 1_000_000, i)
        w.finish()  # type: ignore[no-untyped-call]
    raw = path.read_bytes()
    offsets, pos = [], len(MAGIC)
    while pos + 9 <= len(raw):
        op, length = raw[pos], int.from_bytes(raw[pos + 1 : pos + 9], "little")
        if op == 0x06:
            offsets.append(pos)
        if op == 0x0F:  # data end: the summary follows
            break
        pos += 9 + length
    return offsets


def _damage(path: Path, at: int, data: bytes) -> None:
    raw = bytearray(path.read_bytes())
    raw[at : at + len(data)] = data
    path.write_bytes(bytes(raw))


def _messages_per_chunk(path: Path, offsets: list[int]) -> list[int]:
    """How many messages each chunk holds (each read on its own)."""
    counts = []
    raw = path.read_bytes()
    for i, at in enumerate(offsets):
        length = int.from_bytes(raw[at + 1 : at + 9], "little")
        piece = path.with_suffix(f".chunk{i}")
        piece.write_bytes(MAGIC + raw[at : at + 9 + length])
        counts.append(sum(1 for r in walk(piece, WalkReport()) if isinstance(r, Message)))
    return counts


@pytest.mark.parametrize("summary", [True, False], ids=["with-index", "without-index"])
@pytest.mark.parametrize("kind", ["flipped byte", "zeroed region", "bad length"])
def test_damage_costs_only_the_chunk_it_hits(tmp_path: Path, kind: str, summary: bool) -> None:
    log = tmp_path / "run.mcap"
    offsets = _write(log, summary)
    assert len(offsets) >= 8
    per_chunk = _messages_per_chunk(log, offsets)
    assert sum(per_chunk) == MESSAGES
    hit = 3
    at = offsets[hit]
    if kind == "flipped byte":
        raw = log.read_bytes()
        _damage(log, at + 200, bytes([raw[at + 200] ^ 0x40]))  # inside the compressed records
    elif kind == "zeroed region":
        _damage(log, at, bytes(64))  # the chunk's header and the start of its data
    else:
        _damage(log, at + 1, (2**40).to_bytes(8, "little"))  # a length far past the end of the file
    scan = scan_log(log)
    assert [o for o, _ in scan.damaged] == [at], scan.damaged
    assert scan.messages == MESSAGES - per_chunk[hit]
    assert scan.complete  # the walk went on to the footer
    out = tmp_path / "recovered.mcap"
    again = recover(log, out)
    assert again.messages == MESSAGES - per_chunk[hit]
    clean = scan_log(out)
    assert clean.complete
    assert clean.damaged == []
    assert clean.messages == MESSAGES - per_chunk[hit]


def test_the_commands_report_the_damage_and_go_on(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "run.mcap"
    offsets = _write(log)
    raw = log.read_bytes()
    _damage(log, offsets[2] + 150, bytes([raw[offsets[2] + 150] ^ 0xFF]))
    assert main(["logs", "info", str(log), "--json"]) == 0
    out = capsys.readouterr().out
    info = json.loads(out.strip().splitlines()[-1])
    assert [d["offset"] for d in info["damaged_chunks"]] == [offsets[2]]
    assert f"damaged, skipped: chunk at offset {offsets[2]}" in out
    assert 0 < info["messages"] < MESSAGES
    assert main(["logs", "recover", str(log), str(tmp_path / "r.mcap"), "--json"]) == 0
    rec = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rec["messages"] == info["messages"]
    assert len(rec["damaged_chunks"]) == 1


def _tandem(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "tandem.cli", *args], capture_output=True, text=True, check=False)


@pytest.mark.parametrize("content", [b"", b"hello, this is a text file\n", b"\x89MCAX0\r\n" + bytes(100)])
def test_a_file_that_is_not_mcap_is_an_error(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "not.mcap"
    path.write_bytes(content)
    with pytest.raises(NotMcapError, match="not an MCAP file"):
        scan_log(path)
    for args in (
        ["logs", "info", str(path)],
        ["logs", "recover", str(path), str(tmp_path / "o.mcap")],
        ["replay", str(path), "--check"],
    ):
        proc = _tandem(*args)
        assert proc.returncode == 2, (args, proc.stderr)
        assert "not an MCAP file" in proc.stderr
        assert "Traceback" not in proc.stderr
    assert not (tmp_path / "o.mcap").exists()


def test_an_unwritable_recovery_target_is_an_error(tmp_path: Path) -> None:
    log = tmp_path / "run.mcap"
    _write(log)
    proc = _tandem("logs", "recover", str(log), str(tmp_path / "no" / "such" / "dir" / "out.mcap"))
    assert proc.returncode == 2
    assert "cannot write it" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_a_manifest_result_or_status_of_the_wrong_shape_is_named_not_a_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 25: a string where the manifest's scenario object goes, counts that are strings, loop figures that
    are strings: `logs info` prints what it can, names each and exits 2; a status on r2's key naming r1 is
    filed nowhere (counted under r2)."""
    path = tmp_path / "odd.mcap"
    with path.open("wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="test")
        schema = w.register_schema("tandem.BaseStatus", "jsonschema", b"{}")
        r1 = w.register_channel("tandem/t/robot/r1/status", "json", schema)
        r2 = w.register_channel("tandem/t/robot/r2/status", "json", schema)
        loop = {"loop_ticks": "many", "loop_p50_ms": 1.0, "loop_p99_ms": 2.0, "loop_max_ms": 3.0, "loop_late": 0}
        w.add_message(r1, 1, json.dumps({"robot": "r1", **loop}).encode(), 1, 0)
        w.add_message(r2, 2, json.dumps({"robot": "r1", **loop, "loop_ticks": 5}).encode(), 2, 0)
        w.add_metadata("manifest", {"scenario": json.dumps("assembly"), "seed": json.dumps("zero")})
        w.add_metadata("result", {"rejected": json.dumps({"r1": "3"})})
        w.finish()  # type: ignore[no-untyped-call]
    assert main(["logs", "info", str(path), "--json"]) == 2
    out, err = capsys.readouterr()
    info = json.loads(out.strip().splitlines()[-1])
    assert info["malformed"] == [
        "manifest.scenario: expected an object, found str",
        'result.rejected: expected an object of counts, found {"r1": "3"}',
        'r1\'s last status: loop_ticks is not a number ("many"); its figures left out',
    ]
    assert info["claims_refused"] == {"r2": 1}
    assert info["control_loop"] == {}
    assert "manifest.seed = zero" in out
    assert "loop_ticks is not a number" in err
