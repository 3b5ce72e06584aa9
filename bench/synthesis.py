"""Primitive synthesis: `tandem synthesize` of all six motions of the L at its default budget, as a user runs it.

The target is 10 minutes on two cores (issue: "Robust primitives for any part"); the ratio is the target over
the measured wall time (> 1: within it). The figures also carry how many motions came out robust, so a faster
but worse search shows.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
TARGET_S = 600.0


def run() -> dict[str, Any]:
    """All figures of this benchmark."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "l_shape_synth.toml"
        cmd = [sys.executable, "-m", "tandem.cli", "synthesize", "l_shape", "--out", str(out), "--json"]
        started = time.perf_counter()
        proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, check=True)
        wall = time.perf_counter() - started
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    robust = sum(1 for m in report["motions"] if m["robust"])
    figures: dict[str, Any] = {
        "synthesize_l_shape_s": wall,
        "synthesize_target_ratio": TARGET_S / wall,
        "synthesize_robust_motions": robust,
    }
    print(
        f"synthesize: all six motions of the L in {wall:.0f} s (target {TARGET_S:.0f} s: "
        f"{figures['synthesize_target_ratio']:.1f}x inside it), {robust}/6 robust"
    )
    return figures


if __name__ == "__main__":
    print(json.dumps(run()))
