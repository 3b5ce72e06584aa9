"""One configuration everywhere: the digest of a resolved scenario, and the message that carries it.

Every process of a cell loads the scenario itself (the same file and `--set` overrides), so a process started
with another file or override would silently run another cell: other gains, limits or primitives. The
coordinator publishes the digest of its resolved scenario (`ScenarioDigest` on `tandem/<cell>/scenario`);
each robot daemon and the simulated cell compare it with their own before they move anything.

The digest is the SHA-256 of the resolved scenario as the run manifest holds it (`Scenario.to_dict()`,
JSON with sorted keys), without `source`: the path it was loaded from differs between machines and is not
part of the scenario's identity (`Scenario` compares without it too).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from typing import ClassVar

from messages.scenario import Scenario
from messages.stop_reason import StopReason

SHORT = 12
"""Hex digits of a digest shown in messages: enough to tell two scenarios apart at a glance."""


def canonical_scenario_json(scenario: Scenario) -> str:
    """The resolved scenario as canonical JSON: the manifest's `to_dict()`, keys sorted, no `source`."""
    plain = scenario.to_dict()
    plain.pop("source", None)
    # allow_nan: an unbounded limit may be inf; json writes it as `Infinity`, the same in every process.
    return json.dumps(plain, sort_keys=True, separators=(",", ":"), allow_nan=True)


def scenario_digest(scenario: Scenario) -> str:
    """The SHA-256 (64 hex digits) of `canonical_scenario_json(scenario)`."""
    return hashlib.sha256(canonical_scenario_json(scenario).encode()).hexdigest()


@dataclass(frozen=True)
class ScenarioDigest:
    """The digest of the scenario a cell runs, published by the coordinator at 1 Hz and on query.

    Attributes:
        t_ns: when it was sent [ns; the publisher's monotonic clock].
        source: who publishes it (`coordinator`).
        scenario_name: the scenario's `name`.
        digest: `scenario_digest()` of the publisher's resolved scenario (64 hex digits).
    """

    VERSION: ClassVar[int] = 1

    t_ns: int
    source: str
    scenario_name: str
    digest: str


def mismatch_reason(theirs: ScenarioDigest, own_name: str, own_digest: str, who: str) -> str:
    """The stop reason and error of a process whose scenario is not the cell's.

    Args:
        theirs: the digest received.
        own_name: this process's scenario name.
        own_digest: this process's scenario digest.
        who: this process, as the message should name it (`daemon r1`, `sim cell`).

    Returns:
        e.g. "scenario digest mismatch: coordinator has 3fa2c1d09e8b (assembly), this daemon r1 has
        91bc0f7a2d44 (assembly): run every process of a cell with the same scenario file and --set overrides".
    """
    return (
        f"{StopReason.SCENARIO_MISMATCH.value}: {theirs.source} has {theirs.digest[:SHORT]} ({theirs.scenario_name}),"
        f" this {who} has {own_digest[:SHORT]} ({own_name}): run every process of a cell with the same scenario"
        " file and --set overrides"
    )
