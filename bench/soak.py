"""Soak: one long simulated task at high speed through the whole runtime, watched for leaks and missed periods.

`tandem run warehouse --speed 20` (the longest shipped task: the part crosses the warehouse)
runs as a user runs it. Every 0.5 s the resident memory of each process of the cell (the run with its router
and coordinator, the sim cell, both daemons) is read from /proc. After a warm-up (the first quarter of the run:
imports, compiled kernels, the plan, the first primitives), each process's memory must stay flat: its largest
RSS in the last quarter at most 10 % above its median in the second quarter. The run must succeed with no
dead-man stop, its log must read back complete, and no control tick may run over its period (40 ms) except
while the host itself stalled: a thread of this process wakes every 5 ms and counts the gaps longer than a
control period in which it did not run (this machine's host takes its vCPUs away for 50–140 ms now and then, and
a tick in progress then is late through no fault of the daemon's). Each such stall may make one tick of each
daemon late; more late ticks than that fail the soak. Sim overruns (the simulated world more than 0.1 s of its
clock behind: at 20x, any 5 ms the host takes the CPU away) are reported, not failed on: they are the
simulator's, not a period the runtime missed.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from tandem.config.scenario_file import load_scenario
from tandem.config.shipped import SHIPPED_DIR

REPO = Path(__file__).resolve().parents[1]
SCENARIO = SHIPPED_DIR / "warehouse.toml"
SPEED = 20.0
SAMPLE_S = 0.5
GROWTH_LIMIT = 0.10
PROBE_S = 0.005
DAEMONS = 2


class StallProbe(threading.Thread):
    """Counts the gaps longer than `limit_s` in which a thread that sleeps `PROBE_S` at a time did not run."""

    def __init__(self, limit_s: float) -> None:
        super().__init__(name="stall-probe", daemon=True)
        self.limit_s = limit_s
        self.stalls: list[float] = []
        self._halt = threading.Event()

    def run(self) -> None:
        last = time.monotonic()
        while not self._halt.wait(PROBE_S):
            now = time.monotonic()
            if now - last - PROBE_S > self.limit_s:
                self.stalls.append(now - last - PROBE_S)
            last = now

    def stop(self) -> None:
        self._halt.set()
        self.join(timeout=1.0)


def _rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(entry.name))
            except (OSError, ValueError, IndexError):
                continue
    return out


def _name(pid: int) -> str:
    try:
        args = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return str(pid)
    words = [a.decode(errors="replace") for a in args]
    if "daemon" in words and "--robot" in words:
        return f"daemon {words[words.index('--robot') + 1]}"
    if "sim-cell" in words:
        return "sim cell"
    return "run"


def soak() -> dict[str, Any]:
    """Run it; the figures and whether each criterion held."""
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "soak.mcap"
        cmd = [str(REPO / ".venv" / "bin" / "tandem"), "run", str(SCENARIO), "--speed", str(SPEED)]
        cmd += ["--log", str(log), "--json"]
        period_s = 1.0 / load_scenario(SCENARIO).control.rate_hz
        probe = StallProbe(period_s)
        probe.start()
        started = time.monotonic()
        proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        series: dict[str, list[tuple[float, int]]] = {}
        names: dict[int, str] = {proc.pid: "run"}
        while proc.poll() is None:
            for pid in [proc.pid, *_children(proc.pid)]:
                names.setdefault(pid, _name(pid))
                kb = _rss_kb(pid)
                if kb is not None:
                    series.setdefault(names[pid], []).append((time.monotonic() - started, kb))
            time.sleep(SAMPLE_S)
        out, _ = proc.communicate()
        wall = time.monotonic() - started
        probe.stop()
        summary = json.loads(out.strip().splitlines()[-1])
        info = subprocess.run(
            [str(REPO / ".venv" / "bin" / "tandem"), "logs", "info", str(log), "--json"],
            capture_output=True,
            text=True,
            check=True,
        )
        scan = json.loads(info.stdout.strip().splitlines()[-1])
    growth: dict[str, float] = {}
    for name, samples in series.items():
        if len(samples) < 8:
            continue
        q = len(samples) // 4
        settled = statistics.median(kb for _, kb in samples[q : 2 * q])
        late = max(kb for _, kb in samples[3 * q :])
        growth[name] = late / settled - 1.0
    late_ticks = sum(int(loop["late"]) for loop in summary["control_loop"].values())
    figures = {
        "soak_wall_s": wall,
        "soak_sim_s": summary["sim_time_s"],
        "soak_success": bool(summary["success"]),
        "soak_rss_growth_max": max(growth.values()) if growth else float("nan"),
        "soak_rss_mb_end": {n: s[-1][1] / 1024 for n, s in series.items()},
        "soak_late_ticks": late_ticks,
        "soak_host_stalls": len(probe.stalls),
        "soak_host_stall_max_ms": round(1e3 * max(probe.stalls, default=0.0), 1),
        "soak_sim_overruns": int(summary["sim_overruns"]),
        "soak_deadman_stops": sum(summary["deadman_stops"].values()),
        "soak_log_complete": bool(scan["complete"]) and not scan["damaged_chunks"],
        "soak_log_messages": int(scan["messages"]),
    }
    figures["soak_ok"] = (
        figures["soak_success"]
        and figures["soak_rss_growth_max"] < GROWTH_LIMIT
        and late_ticks <= DAEMONS * len(probe.stalls)
        and figures["soak_deadman_stops"] == 0
        and figures["soak_log_complete"]
    )
    grown = ", ".join(f"{n} {g * 100:+.1f} %" for n, g in sorted(growth.items()))
    print(
        f"soak: {SCENARIO.name} at {SPEED:g}x, {figures['soak_sim_s']:.0f} s simulated in {wall:.0f} s; "
        f"success {figures['soak_success']}; RSS after warm-up {grown} (limit +{GROWTH_LIMIT * 100:.0f} %); "
        f"{late_ticks} late ticks ({len(probe.stalls)} host stalls over the {period_s * 1e3:.0f} ms period, "
        f"longest {figures['soak_host_stall_max_ms']:.0f} ms), {figures['soak_sim_overruns']} sim overruns, "
        f"{figures['soak_deadman_stops']} dead-man stops; log complete {figures['soak_log_complete']} "
        f"({figures['soak_log_messages']} messages): {'OK' if figures['soak_ok'] else 'FAILED'}"
    )
    return figures


def run() -> dict[str, Any]:
    """All figures of this benchmark."""
    return soak()


if __name__ == "__main__":
    if not sys.platform.startswith("linux"):
        print("the soak reads /proc: Linux only", file=sys.stderr)
        sys.exit(2)
    os.chdir(REPO)
    figures = soak()
    print(json.dumps(figures))
    sys.exit(0 if figures["soak_ok"] else 1)
