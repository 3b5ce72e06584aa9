"""`tandem sim-cell SCENARIO --connect ENDPOINT`: the simulated cell as its own process (used by `tandem run`).

Prints one JSON line with the emulated bases' serial devices as soon as they exist, runs the world until SIGTERM
or Ctrl-C, then prints one JSON line with what only the simulation knows (the true part pose, obstacle contact).
With `--held` (what `tandem run` starts) the world steps only within the cell time the coordinator grants on
`tandem/<cell>/sim/clock` (`tandem.cell.sim_clock`). SIGUSR1 silences the tracker (the world goes on), SIGUSR2
brings it back: how tests make the tracker fail; SIGHUP unplugs r1's serial cable (its emulator closes; the
simulated base keeps its last command, as a real Create 2 does). `--hide BODY` and `--switch-off ROBOT` break the
cell from the start (a body the tracker never sees, a base that answers nothing), for `tandem check`'s tests.

The world runs only on the cell's scenario: before printing the ports the cell waits for the coordinator's
scenario digest (`tandem.bus.config_digest`) and compares it with its own; on a mismatch it publishes an event
and exits with an error naming both digests, so `tandem run` fails at once instead of simulating another cell.

`--ros2 ENDPOINT` puts the cell on a ROS 2 graph instead (`tandem.cell.sim_cell.Ros2Graph`): simulated
`diff_drive_controller`s under `/<robot>` and a simulated mocap driver (`/vrpn_mocap/<body>/pose`) on the graph's
Zenoh router, for a `tandem run --backend hardware` whose cell is `protocol = "ros2"` with the ROS 2 tracker
(`--connect` is then not needed: the cell has nothing on the cell bus). The first JSON line gives each robot's
`ros2:` port and each body's topic; the world runs on its own at `--speed` from the start.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
import time
from types import FrameType

from messages.control import Event
from messages.keys import SIM, CellKeys, body_names
from messages.scenario import Scenario
from messages.scenario_digest import ScenarioDigest
from tandem.bus.config_digest import DigestCheck, DigestState, watch_scenario_digest
from tandem.bus.session import Bus, BusConfig, client_security
from tandem.cell.lifetime import die_with_parent
from tandem.cell.sim_cell import Ros2Graph, SimHost
from tandem.cell.sim_clock import clock_key
from tandem.cli.options import (
    add_cell_option,
    add_scenario_options,
    emit_json,
    endpoint,
    non_negative_int,
    positive_number,
    scenario_from_args,
)
from tandem.errors import UsageError

_log = logging.getLogger(__name__)

WAIT_NOTICE_S = 5.0
"""After waiting this long for the coordinator's scenario digest, say so on stderr [s]."""


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `tandem sim-cell`."""
    p = sub.add_parser("sim-cell", help="the simulated world, tracker and emulated bases on the bus")
    add_scenario_options(p, positional=True, default=None)
    p.add_argument("--seed", type=non_negative_int, default=0, help="seed of the simulated world")
    p.add_argument("--speed", type=positive_number, default=1.0, help="sim clock rate against real time")
    p.add_argument(
        "--run-index",
        type=non_negative_int,
        default=0,
        help="run index under --seed: seeded as that run of `tandem trials` (default: 0)",
    )
    p.add_argument(
        "--held",
        action="store_true",
        help="step only within the cell time the coordinator grants (what `tandem run` starts; "
        "without it the world runs on by itself)",
    )
    p.add_argument(
        "--hide",
        action="append",
        default=[],
        metavar="BODY",
        help="leave BODY out of every tracker frame (a broken cell, to see `tandem check` fail; repeatable)",
    )
    p.add_argument(
        "--switch-off",
        action="append",
        default=[],
        metavar="ROBOT",
        help="switch ROBOT's emulated base off: it answers nothing (a broken cell; repeatable)",
    )
    add_cell_option(p)
    p.add_argument(
        "--ros2",
        type=endpoint,
        metavar="ENDPOINT",
        help="put the bases and the tracker on the ROS 2 graph whose Zenoh router is ENDPOINT "
        "(simulated diff_drive_controllers and a mocap driver) instead of ptys and the cell bus",
    )
    p.add_argument(
        "--ros2-dialect",
        choices=("rmw_zenoh", "bridge"),
        default="rmw_zenoh",
        help="with --ros2: rmw_zenoh's keys, attachments and tokens, or zenoh-bridge-ros2dds's keys",
    )
    p.add_argument(
        "--connect", action="append", type=endpoint, default=[], metavar="ENDPOINT", help="Zenoh router endpoint"
    )
    p.set_defaults(run=run)


def check_fault_names(robot_ids: tuple[str, ...], hide: list[str], switch_off: list[str]) -> None:
    """`--hide` names bodies of the cell and `--switch-off` its robots.

    Raises:
        UsageError: a name the cell does not have.
    """
    for flag, names, known in (("--hide", hide, body_names(robot_ids)), ("--switch-off", switch_off, robot_ids)):
        unknown = [n for n in names if n not in known]
        if unknown:
            msg = f"{flag} {unknown[0]!r}: the cell has {', '.join(known)}"
            raise UsageError(msg)


def _wait_for_digest(check: DigestCheck, done: threading.Event, key: str) -> DigestState:
    """The digest verdict, or PENDING when told to stop before one came."""
    started = time.monotonic()
    noticed = False
    while not done.is_set():
        state = check.wait(0.1)
        if state is not DigestState.PENDING:
            return state
        if not noticed and time.monotonic() - started > WAIT_NOTICE_S:
            noticed = True
            _log.warning("sim cell: still waiting for the coordinator's scenario digest on %s", key)
    return DigestState.PENDING


def run(args: argparse.Namespace) -> int:
    """Serve the cell until told to stop.

    Raises:
        UsageError: bad arguments, or a scenario that is not the coordinator's.
    """
    scenario = scenario_from_args(args)
    check_fault_names(scenario.robot_ids, args.hide, args.switch_off)
    if args.ros2 is not None:
        if args.connect or args.held:
            msg = "--ros2 runs the cell on the ROS 2 graph alone: without --connect and --held"
            raise UsageError(msg)
        return _run_on_ros2(args, scenario)
    if not args.connect:
        msg = "give --connect ENDPOINT (the coordinator's router), or --ros2 ENDPOINT"
        raise UsageError(msg)
    done = threading.Event()
    keys = CellKeys(args.cell)
    # Blocking publishers: under congestion a frame waits instead of being dropped (a dropped frame is a control
    # tick a daemon misses, and the world then waits for its command); the world waits for its readers anyway.
    config = BusConfig(mode="client", connect=tuple(args.connect), security=client_security("sim"), block=True)
    with Bus(config) as bus:
        try:
            host = SimHost(
                scenario,
                args.seed,
                bus,
                keys,
                args.speed,
                held=args.held,
                run=args.run_index,
                hidden=frozenset(args.hide),
                switched_off=frozenset(args.switch_off),
            )
        except ValueError as err:
            raise UsageError(str(err)) from err
        if args.held:
            bus.subscribe(clock_key(keys), Event, lambda _k, e: host.on_clock(e))
        check = DigestCheck(scenario, "sim cell")

        def on_digest(received: ScenarioDigest) -> None:
            check.offer(received)

        def on_stop(_sig: int, _frame: FrameType | None) -> None:
            done.set()

        def on_tracker(sig: int, _frame: FrameType | None) -> None:
            host.tracker_enabled = sig == signal.SIGUSR2

        signal.signal(signal.SIGTERM, on_stop)
        signal.signal(signal.SIGINT, on_stop)
        signal.signal(signal.SIGUSR1, on_tracker)
        signal.signal(signal.SIGUSR2, on_tracker)
        signal.signal(signal.SIGHUP, lambda _sig, _frame: host.emulators[0].close())
        die_with_parent()  # a SIGKILLed `tandem run` still ends its simulated cell
        watch_scenario_digest(bus, keys, on_digest)
        verdict = _wait_for_digest(check, done, keys.scenario)
        if verdict is not DigestState.CONFIRMED:
            host.close()
            if verdict is DigestState.PENDING:
                return 0  # stopped before the coordinator answered: nothing ran
            bus.publish(keys.events_from(SIM), Event(0, "sim_cell", "scenario_mismatch", check.mismatch))
            time.sleep(0.1)  # the event leaves before the session closes
            raise UsageError(check.mismatch)
        emit_json({"ports": host.ports, "clock_offsets_s": host.clock_offsets_s})
        bus.declare_token(CellKeys(args.cell).tracker_alive)
        host.start()
        try:
            done.wait()
        finally:
            host.close()
        _emit_truth(host)
    return 0


def _emit_truth(host: SimHost, **more: object) -> None:
    truth = host.truth()
    clock = host.clock_report()
    emit_json(
        {
            **more,
            "t_ns": truth.t_ns,
            "part": list(truth.part),
            "obstacle_contact": truth.obstacle_contact,
            "contact": host.contact,
            "overruns": clock.overruns,
            "slowdowns": clock.slowdowns,
            "command_waits": clock.command_waits,
            "speed": clock.speed,
            "held_s": clock.held_s,
        }
    )


def _run_on_ros2(args: argparse.Namespace, scenario: Scenario) -> int:
    """`--ros2`: the cell on a ROS 2 graph until SIGTERM or Ctrl-C."""
    graph = Ros2Graph(args.ros2, args.ros2_dialect)
    done = threading.Event()

    def on_stop(_sig: int, _frame: FrameType | None) -> None:
        done.set()

    signal.signal(signal.SIGTERM, on_stop)
    signal.signal(signal.SIGINT, on_stop)
    die_with_parent()
    try:
        host = SimHost(
            scenario,
            args.seed,
            None,
            CellKeys(args.cell),
            args.speed,
            run=args.run_index,
            hidden=frozenset(args.hide),
            switched_off=frozenset(args.switch_off),
            ros2=graph,
        )
    except ValueError as err:
        raise UsageError(str(err)) from err
    except ConnectionError as err:
        raise UsageError(f"--ros2 {args.ros2}: {err}") from err
    bodies = {body: graph.pose_topic(body) for body in body_names(scenario.robot_ids)}
    emit_json({"ports": host.ports, "bodies": bodies, "clock_offsets_s": host.clock_offsets_s})
    host.start()
    try:
        done.wait()
    finally:
        host.close()
    # What each simulated controller took and refused (commands without their attachment, stale stamps).
    _emit_truth(host, controllers=host.controller_counts())
    return 0
