"""Runtime latency: tracker frame published → Drive Direct bytes on the base's serial line, at 100 Hz.

Headline figures (`latency_p50_ms`, `latency_p99_ms`, `missed_periods`): publication to the daemon's own stamp
right after its serial write (from the `SerialTraffic` it publishes per tick). `*_read_*`: to the emulator
reading the bytes, which adds this process's pty thread. `daemon_*`: the daemon's own share, frame received to
bytes written, from the loop statistics in its last `BaseStatus`.

The platform's floor, measured in the same run: `platform_stalls_per_min` counts how often a process spinning on
the CPU (nothing to wait for) did not run for more than 5 ms, `platform_stall_max_ms` the longest. On a virtual
machine whose host takes its vCPUs away (this one: 8–33 stalls per 10 s, up to 100 ms, with steal time reported
as zero), no process chain can meet a 5 ms 99th percentile, and the bare baseline shows it.

A real `tandem daemon` process (control at 100 Hz) connects to a router in this process and drives a Create 2
emulator on a real pseudo-terminal; this process publishes tracker frames at 100 Hz for `seconds`. Latency is
the time from a frame's publication to the emulator reading the command it caused (CLOCK_MONOTONIC is
system-wide, so both ends share it). A missed period is a frame without its command, or whose command came
after the next frame was due. The baseline is a bare Zenoh subscriber process that writes 5 bytes (the frame's
number) to its own pty for every frame: the transport and the serial line without our decoding, estimator,
follower and driver. The two take turns in 10 s blocks on separate keys, so both see the same host.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from messages.codec import encode, from_dict
from messages.control import WheelCommand
from messages.keys import CellKeys
from messages.runtime import BaseStatus
from messages.tracker import BodyPose, TrackerFrame
from sim_backend.create2_emulator import Create2Emulator
from tandem.bus.session import Bus, router
from tandem.run.host import daemon_command

REPO = Path(__file__).resolve().parents[1]
SCENARIO = REPO / "tests" / "data" / "tiny_task.toml"
KEYS = CellKeys("bench")
DRIVE_DIRECT = 145
RATE_HZ = 100.0
BLOCK_S = 10.0  # the two chains take turns in blocks this long
BASE_SEQ = 1_000_000  # frame numbers of the daemon's measurement

BARE = """
import os, sys, time, zenoh, json
c = zenoh.Config()
c.insert_json5("mode", '"client"')
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("scouting/gossip/enabled", "false")
c.insert_json5("connect/endpoints", json.dumps(sys.argv[2:]))
fd = os.open(sys.argv[1], os.O_RDWR | os.O_NOCTTY)
s = zenoh.open(c)
# The frame's number in the command's 4 data bytes: each write is attributed to the frame that caused it.
sub = s.declare_subscriber(
    "tandem/bare/tracker/frame",
    lambda sample: os.write(fd, b"\\x91" + (json.loads(sample.payload.to_bytes())["seq"] % 2**32).to_bytes(4, "big")),
)
print("up", flush=True)
sys.stdin.read()
"""


STALL_NS = 5_000_000


def platform_stalls(seconds: float) -> dict[str, float]:
    """Spin for `seconds`; count the gaps longer than 5 ms in which this process did not run."""
    end = time.monotonic_ns() + round(seconds * 1e9)
    last = time.monotonic_ns()
    gaps: list[int] = []
    while last < end:
        now = time.monotonic_ns()
        if now - last > STALL_NS:
            gaps.append(now - last)
        last = now
    return {"per_min": len(gaps) * 60.0 / seconds, "max_ms": max(gaps, default=0) / 1e6}


def _publish(bus: Bus, key: str, seconds: float, payload_for: Any) -> list[int]:
    """Frames on `key` at RATE_HZ for `seconds`; returns each frame's publication time [ns]."""
    period = round(1e9 / RATE_HZ)
    n = round(seconds * RATE_HZ)
    published = []
    start = time.monotonic_ns() + period
    for k in range(n):
        due = start + k * period
        delay = (due - time.monotonic_ns()) / 1e9
        if delay > 0:
            time.sleep(delay)
        t = time.monotonic_ns()
        bus.publish_raw(key, payload_for(k, t))
        published.append(t)
    time.sleep(0.1)
    return published


def _figures(published: list[int], received: list[int], ticked: list[int]) -> dict[str, float]:
    """Latency, missed periods and period jitter from publication and reception times [ns].

    The k-th command answers frame `ticked[k]` (from the daemon's `cmd` messages, or the bare baseline's data
    bytes). A missed period is a frame without its command, or a command that came after the next frame was due.
    """
    pub = np.array(published, dtype=np.int64)
    pairs = [(k, t) for k, t in zip(ticked, received, strict=False) if 0 <= k < len(pub)]
    cause = np.array([k for k, _ in pairs], dtype=np.int64)
    rec = np.array([t for _, t in pairs], dtype=np.int64)
    latency_ms = (rec - pub[cause]) / 1e6
    period_ms = 1e3 / RATE_HZ
    answered = np.zeros(len(pub), dtype=bool)
    answered[cause] = True
    intervals = np.diff(rec) / 1e6
    intervals = intervals[intervals < 1e3 * BLOCK_S / 2]  # not across the other target's block
    return {
        "p50": float(np.percentile(latency_ms, 50)),
        "p99": float(np.percentile(latency_ms, 99)),
        "missed": int(np.count_nonzero(~answered)) + int(np.count_nonzero(latency_ms > period_ms)),
        "jitter_p99": float(np.percentile(np.abs(intervals - period_ms), 99)) if len(intervals) else 0.0,
    }


class _Daemon:
    """A real `tandem daemon` on its own emulated base, and what it publishes about every tick."""

    def __init__(self, bus: Bus) -> None:
        self.emu = Create2Emulator()
        # Frames pause while the bare baseline has its turn: no stale-tracking stop (an extra write) meanwhile.
        cmd = daemon_command(
            SCENARIO, ["control.rate_hz=100"], "r1", "r2", self.emu.port, bus.locators(), "bench", 3600.0
        )
        self.proc = subprocess.Popen(cmd, stderr=subprocess.DEVNULL)
        if not self.emu.wait_for(DRIVE_DIRECT, 1, timeout_s=30.0):  # wake() sends one stop
            self.close()
            msg = "the daemon never woke the emulated base"
            raise RuntimeError(msg)
        self.seqs: list[int] = []  # frame numbers of the tick commands, in order
        # Per tick the daemon publishes the bytes it wrote (SerialTraffic, stamped right after the write) and
        # then the command: the write time of each tick, on the same system-wide monotonic clock.
        self.writes: list[tuple[int, int]] = []  # (frame number, write time [ns])
        self.statuses: list[BaseStatus] = []
        self._last_tx = 0
        self.lock = threading.Lock()
        bus.subscribe_raw(KEYS.robot("r1", "**"), self._on_robot)
        self.before = 0

    def _on_robot(self, sample: Any) -> None:
        raw = json.loads(sample.payload.to_bytes())
        with self.lock:
            if raw.get("type") == "SerialTraffic" and raw["direction"] == "tx" and raw["data_hex"][:2] == "91":
                self._last_tx = int(raw["t_ns"])
            elif raw.get("type") == "WheelCommand":
                cmd = from_dict(WheelCommand, raw)
                if cmd.tick and cmd.frame_seq >= BASE_SEQ:
                    self.seqs.append(cmd.frame_seq - BASE_SEQ)
                    self.writes.append((cmd.frame_seq - BASE_SEQ, self._last_tx))
            elif raw.get("type") == "BaseStatus":
                self.statuses.append(from_dict(BaseStatus, raw))

    def figures(self, published: list[int]) -> dict[str, float]:
        pairs = list(zip(self.emu.received, self.emu.received_ns, strict=True))[self.before :]
        received = [t for (op, _), t in pairs if op == DRIVE_DIRECT]
        with self.lock:
            out = _figures(published, received, list(self.seqs))
            written = list(self.writes)
            last = self.statuses[-1]
        lat = np.array([(t - published[k]) / 1e6 for k, t in written if 0 <= k < len(published)])
        ticked = {k for k, _ in written}
        out["write_p50"] = float(np.percentile(lat, 50))
        out["write_p99"] = float(np.percentile(lat, 99))
        late = int(np.sum(lat > 1e3 / RATE_HZ))
        out["write_missed"] = sum(1 for k in range(len(published)) if k not in ticked) + late
        out["daemon_p50"], out["daemon_p99"], out["daemon_max"] = last.loop_p50_ms, last.loop_p99_ms, last.loop_max_ms
        out["daemon_late"] = last.loop_late
        return out

    def close(self) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=10)
        self.emu.close()


class _Bare:
    """The baseline: a bare Zenoh subscriber process that writes each frame's number to a pty."""

    def __init__(self, bus: Bus) -> None:
        self.emu = Create2Emulator()
        self.proc = subprocess.Popen(
            [sys.executable, "-c", BARE, self.emu.port, *bus.locators()], stdin=subprocess.PIPE, stdout=subprocess.PIPE
        )
        assert self.proc.stdout is not None
        self.proc.stdout.readline()

    def figures(self, published: list[int]) -> dict[str, float]:
        pairs = [
            (int.from_bytes(data, "big"), t)
            for (op, data), t in zip(self.emu.received, self.emu.received_ns, strict=True)
            if op == DRIVE_DIRECT
        ]
        return _figures(published, [t for _, t in pairs], [k for k, _ in pairs])

    def close(self) -> None:
        self.proc.kill()
        self.proc.wait(timeout=10)
        self.emu.close()


def _interleaved(bus: Bus, seconds: float) -> tuple[dict[str, float], dict[str, float]]:
    """Both chains, `seconds` each, in alternating blocks of BLOCK_S: the host's mood changes minute by minute,
    and measured one after the other the two saw different machines (30 and 156 stalls a minute in two runs)."""
    bodies = (BodyPose("r1", 1.0, 1.0, 0.0), BodyPose("r2", 2.0, 1.0, 0.0))
    bare, ours = _Bare(bus), _Daemon(bus)
    try:
        time.sleep(1.0)  # subscriptions settle
        ours.before = len(ours.emu.received_ns)
        published: dict[str, list[int]] = {"bare": [], "ours": []}
        keys = {"bare": "tandem/bare/tracker/frame", "ours": KEYS.tracker_frame}
        base = {"bare": 0, "ours": BASE_SEQ}  # the daemon's first tick is its first frame
        blocks = max(1, round(seconds / BLOCK_S))
        for _ in tqdm(range(blocks), desc="runtime latency", unit="block", disable=None):
            for name in ("bare", "ours"):
                done = len(published[name])

                def frame(k: int, t: int, n: str = name, first: int = done) -> bytes:
                    return encode(TrackerFrame(t, base[n] + first + k, bodies))

                published[name] += _publish(bus, keys[name], seconds / blocks, frame)
        time.sleep(0.7)  # one more status (2 Hz) with every tick in it
        return bare.figures(published["bare"]), ours.figures(published["ours"])
    finally:
        ours.close()
        bare.close()


def run(seconds: float = 60.0) -> dict[str, Any]:
    """The runtime figures for `make bench`."""
    # The emulator's reading thread shares this process's GIL with the publisher: at CPython's 5 ms switch
    # interval it read commands late, which is the harness, not the daemon.
    sys.setswitchinterval(0.0005)
    floor = platform_stalls(min(seconds, 10.0))
    with router() as bus:
        bare, ours = _interleaved(bus, seconds)
    out = {
        "latency_p50_ms": round(ours["write_p50"], 3),
        "latency_p99_ms": round(ours["write_p99"], 3),
        "missed_periods": ours["write_missed"],
        "latency_read_p50_ms": round(ours["p50"], 3),
        "latency_read_p99_ms": round(ours["p99"], 3),
        "missed_periods_read": ours["missed"],
        "period_jitter_p99_ms": round(ours["jitter_p99"], 3),
        "latency_bare_p50_ms": round(bare["p50"], 3),
        "latency_bare_p99_ms": round(bare["p99"], 3),
        "missed_periods_bare": bare["missed"],
        # Like for like: both read by an emulator on the pty, in this process.
        "latency_vs_bare_p50": round(ours["p50"] / bare["p50"], 2) if bare["p50"] > 0 else None,
        "latency_vs_bare_p99": round(ours["p99"] / bare["p99"], 2) if bare["p99"] > 0 else None,
        "daemon_p50_ms": round(ours["daemon_p50"], 3),
        "daemon_p99_ms": round(ours["daemon_p99"], 3),
        "daemon_max_ms": round(ours["daemon_max"], 3),
        "daemon_late_ticks": ours["daemon_late"],
        "platform_stalls_per_min": round(floor["per_min"], 1),
        "platform_stall_max_ms": round(floor["max_ms"], 1),
    }
    n = round(seconds * RATE_HZ)
    print(
        f"runtime: frame → bytes written p50 {out['latency_p50_ms']} ms, p99 {out['latency_p99_ms']} ms, missed "
        f"{out['missed_periods']} of {n}; → read by the emulator p50 {out['latency_read_p50_ms']} ms, p99 "
        f"{out['latency_read_p99_ms']} ms, missed {out['missed_periods_read']}; period jitter p99 "
        f"{out['period_jitter_p99_ms']} ms\n"
        f"runtime: bare Zenoh + pty, interleaved with it, read by the emulator: p50 {out['latency_bare_p50_ms']} ms, "
        f"p99 {out['latency_bare_p99_ms']} ms, missed {out['missed_periods_bare']} of {n} (ours/bare p50 "
        f"{out['latency_vs_bare_p50']}, p99 {out['latency_vs_bare_p99']})\n"
        f"runtime: the daemon's own part (frame received → bytes written) p50 {out['daemon_p50_ms']} ms, p99 "
        f"{out['daemon_p99_ms']} ms, max {out['daemon_max_ms']} ms, {out['daemon_late_ticks']} ticks over a period; "
        f"platform: a spinning process stalled > 5 ms {out['platform_stalls_per_min']} times/min, longest "
        f"{out['platform_stall_max_ms']} ms"
    )
    return out


if __name__ == "__main__":
    import json

    print(json.dumps(run(float(sys.argv[1]) if len(sys.argv) > 1 else 60.0)))
