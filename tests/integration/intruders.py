"""Uninvited and unauthorised sessions on a running cell's bus (the runtime's end-to-end test carries them).

While the task runs, one session without credentials tries to join (and must be refused), and the cell's
`operator` identity, authenticated but allowed only to e-stop, re-sends a real schedule of the run stretched to
1.5 m to robot r1 every 50 ms — what moved a robot 1.5 m on the open bus. None of it may reach the daemon.

It also looks where a compromised child would look for the other identities' passwords (issue 25, least
privilege): the run's credentials directory, and each child's environment and command line in /proc. Each child
holds its own password only, read once from a pipe; no file or environment of the run holds any.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from pathlib import Path

from messages.control import Schedule
from tandem.bus.security import CREDENTIALS_ENV, BusSecurity
from tandem.bus.session import BusOpenError, client
from tandem.run.host import RunningCell

FORGED_DISTANCE_M = 1.5


class Intruders:
    """Start with `attach` (a `run_sim` on_ready hook), `stop` after the run, then read the counters."""

    def __init__(self) -> None:
        self.seen: list[Schedule] = []  # every r1 schedule on the router, the coordinator's and anything forged
        self.exposed: list[str] = []  # where a password of the run was found that a child could read
        self.pipes: dict[str, str] = {}  # each child's credentials variable
        self.refused: list[bool] = []
        self.attempts = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def attach(self, cell: RunningCell) -> None:
        self._look_for_secrets(cell)
        cell.bus.subscribe(cell.keys.robot("r1", "schedule"), Schedule, lambda _k, s: self.seen.append(s))
        self._thread = threading.Thread(target=self._attack, args=(cell,), daemon=True)
        self._thread.start()

    def _look_for_secrets(self, cell: RunningCell) -> None:
        assert cell.credentials is not None
        secrets = [p.encode() for p in cell.credentials.passwords.values()]
        for path in sorted(cell.credentials.directory.iterdir()):
            if any(secret in path.read_bytes() for secret in secrets):
                self.exposed.append(str(path))
        for name, proc in cell.children.items():
            raw = {part: Path(f"/proc/{proc.pid}/{part}").read_bytes() for part in ("environ", "cmdline")}
            self.exposed += [
                f"{name}: /proc/{proc.pid}/{part}" for part, data in raw.items() if any(s in data for s in secrets)
            ]
            environ = dict(item.split(b"=", 1) for item in raw["environ"].split(b"\0") if b"=" in item)
            self.pipes[name] = environ.get(CREDENTIALS_ENV.encode(), b"").decode()

    def _attack(self, cell: RunningCell) -> None:
        try:
            client(cell.bus.locators()).close()
            self.refused.append(False)
        except BusOpenError:
            self.refused.append(True)
        assert cell.credentials is not None  # a sim run's bus has per-run passwords
        creds = BusSecurity(credentials=cell.credentials.credentials("operator"))
        with client(cell.bus.locators(), creds) as op:
            while not self._stop.is_set():
                if self.seen:
                    forged = dataclasses.replace(self.seen[0], distance_m=FORGED_DISTANCE_M)
                    op.publish(cell.keys.robot("r1", "schedule"), forged)
                    self.attempts += 1
                time.sleep(0.05)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10.0)
