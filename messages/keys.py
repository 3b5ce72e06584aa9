"""The Zenoh key layout: everything of one cell lives under `tandem/<cell>/`.

| key | message | publisher |
|---|---|---|
| `tandem/<cell>/tracker/frame` | `TrackerFrame` | tracker bridge or simulated tracker |
| `tandem/<cell>/estimate` | `Estimate` | coordinator |
| `tandem/<cell>/plan` | `Plan` | coordinator |
| `tandem/<cell>/events/<identity>` | `Event` | every process, each on its own identity's key |
| `tandem/<cell>/estop/<identity>` | `EStop` | anyone, each on its own identity's key (the source of record) |
| `tandem/<cell>/robot/<id>/schedule` | `Schedule` | coordinator |
| `tandem/<cell>/robot/<id>/cmd` | `WheelCommand` | robot daemon (what it sent to its base) |
| `tandem/<cell>/robot/<id>/status` | `BaseStatus` | robot daemon |
| `tandem/<cell>/robot/<id>/serial` | `SerialTraffic` | robot daemon (raw bytes to and from the base) |
| `tandem/<cell>/robot/<id>/clock` | `ClockEcho` | robot daemon (its host's clock, answering a probe) |
| `tandem/<cell>/clock/probe` | `ClockProbe` | coordinator (`tandem check`: every daemon's host clock) |
| `tandem/<cell>/robot/<id>/alive` | liveliness token | robot daemon |
| `tandem/<cell>/coordinator/alive` | liveliness token | coordinator |
| `tandem/<cell>/tracker/alive` | liveliness token | tracker source |
| `tandem/<cell>/sim/contacts` | `ContactForces` | sim cell (simulation only) |
| `tandem/<cell>/scenario` | `ScenarioDigest` (published at 1 Hz, and answered on query) | coordinator |
"""

from __future__ import annotations

import re
from dataclasses import dataclass

_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")

PART_BODY = "part"
"""The tracked body that is the part (every other tracked body is a robot)."""

DEFAULT_ROBOT_IDS: tuple[str, str] = ("r1", "r2")
"""The robots of a cell whose scenario names none (`[robot] ids`): the one place "r1" and "r2" are spelled."""


COORDINATOR, SIM, TRACKER, OPERATOR = "coordinator", "sim", "tracker", "operator"
"""The cell's processes that are not robots, by name (their key chunks and bus identities)."""
PROCESSES = (COORDINATOR, SIM, TRACKER, OPERATOR)

NOT_ROBOT_NAMES = (PART_BODY, *PROCESSES)
"""Names a robot cannot have: the part's, and the cell's other processes'."""


def body_names(robot_ids: tuple[str, ...]) -> tuple[str, ...]:
    """Every tracked body of a cell: the part, then each robot."""
    return (PART_BODY, *robot_ids)


def partner_of(robot_ids: tuple[str, ...], robot: str) -> str:
    """The other robot of a two-robot team.

    Raises:
        ValueError: `robot` is not one of `robot_ids`, or the team is not two robots.
    """
    if len(robot_ids) != 2 or robot not in robot_ids:
        msg = f"robot {robot!r} has no partner in the team {list(robot_ids)}"
        raise ValueError(msg)
    return robot_ids[1] if robot == robot_ids[0] else robot_ids[0]


def is_key_chunk(name: str) -> bool:
    """`name` can be one chunk of a Zenoh key (a cell or robot name)."""
    return bool(_NAME.match(name))


@dataclass(frozen=True)
class CellKeys:
    """Keys of one cell.

    Attributes:
        cell: the cell name (one key chunk: letters, digits, `_`, `-`).
    """

    cell: str

    def __post_init__(self) -> None:
        if not _NAME.match(self.cell):
            msg = f"cell name {self.cell!r} must be one key chunk of letters, digits, '_' or '-'"
            raise ValueError(msg)

    @property
    def root(self) -> str:
        """`tandem/<cell>`."""
        return f"tandem/{self.cell}"

    @property
    def all(self) -> str:
        """Everything of the cell (what the recorder subscribes to)."""
        return f"{self.root}/**"

    @property
    def tracker_frame(self) -> str:
        """Tracker frames."""
        return f"{self.root}/tracker/frame"

    @property
    def tracker_alive(self) -> str:
        """The tracker source's liveliness token."""
        return f"{self.root}/tracker/alive"

    @property
    def estimate(self) -> str:
        """The coordinator's body estimates."""
        return f"{self.root}/estimate"

    @property
    def plan(self) -> str:
        """The task plan."""
        return f"{self.root}/plan"

    @property
    def events(self) -> str:
        """Events of every process: `events/<identity>` (what a subscriber subscribes to)."""
        return f"{self.root}/events/*"

    def events_from(self, identity: str) -> str:
        """The key `identity` reports its events on (only that identity may publish there)."""
        if not _NAME.match(identity):
            msg = f"identity {identity!r} must be one key chunk of letters, digits, '_' or '-'"
            raise ValueError(msg)
        return f"{self.root}/events/{identity}"

    @property
    def estop(self) -> str:
        """Every e-stop: `estop/<identity>` (what the robots and the coordinator subscribe to)."""
        return f"{self.root}/estop/*"

    def estop_from(self, identity: str) -> str:
        """The key `identity` e-stops on; the router lets only that identity publish there, so the key's last
        chunk, not the payload's `source`, says who stopped the cell."""
        if not _NAME.match(identity):
            msg = f"identity {identity!r} must be one key chunk of letters, digits, '_' or '-'"
            raise ValueError(msg)
        return f"{self.root}/estop/{identity}"

    @staticmethod
    def estop_identity(key: str) -> str:
        """Who sent the e-stop received on `key` (its last chunk)."""
        return key.rsplit("/", 1)[-1]

    def writer_of(self, key: str) -> str:
        """The identity that may publish on `key` (the router admits only it there): a robot's keys but its
        schedule are the robot's, `events/<id>` and `estop/<id>` are `<id>`'s, the tracker frames are the
        tracker's (or the simulated cell's: `tracker` names both), `sim/contacts` the sim's, everything else of
        the cell the coordinator's; `?` outside the cell."""
        if not key.startswith(self.root + "/"):
            return "?"
        parts = key[len(self.root) + 1 :].split("/")
        head = parts[0]
        if head == "robot" and len(parts) >= 3:
            return COORDINATOR if parts[2] == "schedule" else parts[1]
        if head in ("events", "estop") and len(parts) == 2:
            return parts[1]
        if head == "tracker":
            return TRACKER
        if key == self.sim_contacts:
            return SIM
        return COORDINATOR

    @property
    def sim_contacts(self) -> str:
        """The simulated contact forces."""
        return f"{self.root}/sim/contacts"

    @property
    def scenario(self) -> str:
        """The digest of the cell's resolved scenario (every process checks its own against it)."""
        return f"{self.root}/scenario"

    @property
    def clock_probe(self) -> str:
        """Questions for every daemon's host clock (`tandem check`)."""
        return f"{self.root}/clock/probe"

    @property
    def coordinator_alive(self) -> str:
        """The coordinator's liveliness token."""
        return f"{self.root}/coordinator/alive"

    def robot(self, robot: str, leaf: str) -> str:
        """`tandem/<cell>/robot/<robot>/<leaf>` (leaf: schedule, cmd, status, serial, clock, alive)."""
        if not _NAME.match(robot):
            msg = f"robot id {robot!r} must be one key chunk of letters, digits, '_' or '-'"
            raise ValueError(msg)
        return f"{self.root}/robot/{robot}/{leaf}"
