"""The run host's children (issue 21 §3, one run host): robots stop before the infrastructure, codes by name."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from tandem.run.host import Children

# A child that notes its SIGTERM in a shared file (one line, its name), then exits with its own status.
_CHILD = """
import signal, sys, time
name, log, status = sys.argv[1], sys.argv[2], int(sys.argv[3])
def stop(_s, _f):
    with open(log, "a") as f:
        f.write(name + "\\n")
    time.sleep(0.2)  # the next group must wait for this one
    sys.exit(status)
signal.signal(signal.SIGTERM, stop)
print("ready", flush=True)
while True:
    time.sleep(0.05)
"""


def test_robot_daemons_stop_before_the_infrastructure_and_report_their_codes_by_name(tmp_path: Path) -> None:
    log = tmp_path / "stops.txt"
    children = Children(lambda _identity: dict(os.environ))
    for name, status, infra in (("sim", 0, True), ("a", 3, False), ("b", 4, False), ("tracker", 0, True)):
        proc = children.start(
            name, [sys.executable, "-c", _CHILD, name, str(log), str(status)], name, infrastructure=infra,
            pipe_stdout=True,
        )  # fmt: skip
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "ready"
    children.stop()
    order = log.read_text().split()
    assert sorted(order[:2]) == ["a", "b"]  # the robots first, whatever order they were started in
    assert sorted(order[2:]) == ["sim", "tracker"]
    assert children.exit_codes(("a", "b", "c")) == {"a": 3, "b": 4}  # by name; a robot never started is absent
    for proc in children.processes.values():
        assert proc.stdout is not None
        proc.stdout.close()
