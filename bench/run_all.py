"""Run every benchmark; the last line of stdout is one JSON object holding all their figures."""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench import lockstep, log_figures, mechanics, runtime, soak, success, synthesis, task


def main() -> int:
    """Run the benchmarks in order and print their merged figures."""
    figures: dict[str, object] = {}
    for module in (mechanics, lockstep, task, synthesis, runtime, success, log_figures, soak):
        figures.update(module.run())
    print(json.dumps(figures, separators=(",", ":")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
