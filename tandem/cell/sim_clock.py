"""The simulated cell's clock as the coordinator holds it: grants of cell time on `tandem/<cell>/sim/clock`.

In a `tandem run` on the simulated backend the world steps one control period at a time and only within the cell
time the coordinator has granted (`tandem.cell.sim_cell`): the coordinator grants the end of each of its waits
(a sensing window, a primitive), so deciding costs no cell time, as in the lockstep trials, and every wait ends on
a period boundary, where the world stops. A grant is an `Event` of kind `CLOCK_KIND` whose `t_ns` is the cell
time granted, published again while the coordinator waits (one lost on the way costs a retry, not the run).
The robot daemons hear the grants too: a held clock is a simulated one, whose time is what their timeouts follow.
"""

from __future__ import annotations

from geometry.units import NS
from messages.control import Event
from messages.keys import COORDINATOR, CellKeys
from messages.scenario import Scenario

CLOCK_KIND = "clock"
"""The `Event` kind of a clock grant (its `t_ns`: the cell time granted [ns])."""


def clock_key(keys: CellKeys) -> str:
    """Where the coordinator grants a held sim clock its cell time: `tandem/<cell>/sim/clock`."""
    return f"{keys.root}/sim/clock"


def clock_grant(t_ns: int) -> Event:
    """The grant of cell time up to `t_ns` [ns]."""
    return Event(t_ns, COORDINATOR, CLOCK_KIND, f"the cell may run to t = {t_ns / NS:.3f} s")


def period_ns(scenario: Scenario) -> int:
    """The simulated world's control period [ns] (`substeps` tracker frames): its periods end at multiples of it."""
    substeps = max(1, round(scenario.tracker.rate_hz / scenario.control.rate_hz))
    return substeps * round(NS / (scenario.control.rate_hz * substeps))


def period_end(t_ns: int, period: int) -> int:
    """The first period boundary at or after `t_ns` [ns]: where a world granted `t_ns` stops."""
    return -(-t_ns // period) * period
