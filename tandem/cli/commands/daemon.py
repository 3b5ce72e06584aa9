"""`tandem daemon --robot ID --port DEV`: the on-robot daemon (see `tandem.cell.daemon`)."""

from __future__ import annotations

import argparse
import gc
import logging
import signal
import sys
import threading
import time
from types import FrameType

from drivers.base import DifferentialBase, SerialTap
from drivers.errors import DriverError
from drivers.registry import DEFAULT_PROTOCOL, UnknownProtocolError, protocol_names
from drivers.registry import open_base as open_registered_base
from messages.keys import CellKeys, partner_of
from messages.scenario import Scenario
from tandem.bus.session import Bus, BusConfig, client_security
from tandem.cell.daemon import DaemonSettings, RobotDaemon
from tandem.cell.lifetime import die_with_parent
from tandem.cell.realtime import RealtimeError, make_realtime
from tandem.cli.options import (
    add_cell_option,
    add_keys_option,
    add_scenario_options,
    endpoint,
    positive_number,
    scenario_from_args,
)
from tandem.errors import UsageError

_log = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `tandem daemon`."""
    p = sub.add_parser("daemon", help="the on-robot daemon: follow schedules, drive the base, report status")
    add_scenario_options(p, positional=True, default=None)
    p.add_argument("--robot", required=True, metavar="ID", help="this robot's id (r1 or r2)")
    p.add_argument("--partner", default=None, metavar="ID", help="the other robot's id (default: the other of r1/r2)")
    p.add_argument("--port", required=True, metavar="DEV", help="serial device of the base")
    p.add_argument(
        "--protocol",
        choices=protocol_names(),
        default=DEFAULT_PROTOCOL,
        help=f"base protocol (default: {DEFAULT_PROTOCOL})",
    )
    add_keys_option(p)
    p.add_argument(
        "--insecure", action="store_true", help="allow --listen off loopback without --keys (an isolated network)"
    )
    add_cell_option(p)
    p.add_argument(
        "--connect",
        action="append",
        type=endpoint,
        default=[],
        metavar="ENDPOINT",
        help="Zenoh endpoint, e.g. tcp/10.0.0.2:7447",
    )
    p.add_argument(
        "--tracking-timeout",
        type=positive_number,
        default=DaemonSettings.tracking_timeout_s,
        metavar="S",
        help=f"stop the base when no tracker frame came for S seconds (default: {DaemonSettings.tracking_timeout_s})",
    )
    p.add_argument(
        "--sensor-timeout",
        type=positive_number,
        default=DaemonSettings.sensor_timeout_s,
        metavar="S",
        help="a fault (base stopped, the cell stopped) when the base sent no sensor frame for S seconds "
        f"(default: {DaemonSettings.sensor_timeout_s})",
    )
    p.add_argument(
        "--listen", action="append", type=endpoint, default=[], metavar="ENDPOINT", help="Zenoh endpoint to listen on"
    )
    p.add_argument(
        "--realtime",
        type=int,
        default=None,
        metavar="PRIO",
        help="run under SCHED_FIFO at PRIO (1-99; 50 is a usual choice) with memory locked; fails if not permitted",
    )
    p.add_argument(
        "--clock-offset",
        type=float,
        default=0.0,
        metavar="S",
        help="simulation only: this host's wall clock reads S seconds off (what the simulated cell drew for it; "
        "nothing of the control reads the wall clock, `tandem check` measures it)",
    )
    p.add_argument(
        "--log-level",
        choices=("debug", "info", "warning"),
        default="info",
        help="what the daemon logs to stderr (default: info, every event)",
    )
    p.set_defaults(run=run)


def base_port(protocol: str, port: str, scenario: Scenario, robot: str) -> str:
    """`port` as the base's driver takes it: a ROS 2 base's URL gets the robot's wheel base from the scenario
    (its calibration's, or the nominal one) unless it names one, so v, ω and the wheel speeds agree with the
    follower's model."""
    if protocol != "ros2" or "wheel_base_m=" in port:
        return port
    cal = scenario.calibration_of(robot)
    wheel_base = scenario.base.wheel_base_m if cal.wheel_base_m is None else cal.wheel_base_m
    return f"{port}{'&' if '?' in port else '?'}wheel_base_m={wheel_base!r}"


def open_base(protocol: str, port: str, tap: SerialTap | None = None) -> DifferentialBase:
    """The driver of a registered base protocol (`drivers.registry`); `tap` sees the raw serial traffic.

    Raises:
        UsageError: `protocol` is not registered.
    """
    try:
        return open_registered_base(protocol, port, tap=tap)
    except UnknownProtocolError as err:
        raise UsageError(str(err)) from err


def run(args: argparse.Namespace) -> int:
    """Run until SIGTERM or Ctrl-C; the base is stopped on every exit path.

    Raises:
        UsageError: bad arguments, a base that cannot be woken, or a scenario that is not the coordinator's.
    """
    scenario = scenario_from_args(args)
    if args.robot not in scenario.robot_ids:
        msg = f"--robot {args.robot!r} is not one of the scenario's robots ({', '.join(scenario.robot_ids)})"
        raise UsageError(msg)
    partner = args.partner or partner_of(scenario.robot_ids, args.robot)
    if not args.connect and not args.listen:
        msg = "give --connect ENDPOINT (the coordinator's router) or --listen ENDPOINT"
        raise UsageError(msg)
    from tandem.bus.security import check_listen  # its SecurityError exits 2 like bad input (tandem.cli)

    check_listen(args.listen, args.keys is not None, args.insecure, "Pass --keys DIR (`tandem keys`)")
    # A daemon on a robot logs every event (its journal is the robot's record); `tandem run` passes `warning`.
    logging.getLogger().setLevel(min(logging.getLogger().level, getattr(logging, args.log_level.upper())))
    # A thread waiting for the GIL gets it after at most the switch interval: at CPython's 5 ms the frame
    # callback waited behind the watchdog often enough to make the 99th percentile latency 6 ms.
    sys.setswitchinterval(0.0005)
    done = threading.Event()
    fatal: list[str] = []

    def on_fatal(reason: str) -> None:
        fatal.append(reason)
        done.set()

    def on_signal(_sig: int, _frame: FrameType | None) -> None:
        done.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    if args.realtime is not None:
        try:
            make_realtime(args.realtime)  # before any thread starts: they inherit the policy
        except RealtimeError as err:
            raise UsageError(f"--realtime {args.realtime}: {err}") from err
    die_with_parent()  # a SIGKILLed `tandem run` still stops this daemon (and its base) through SIGTERM
    # The tap needs the daemon, which needs the driver: the holder closes the loop once both exist.
    holder: list[RobotDaemon] = []
    port = base_port(args.protocol, args.port, scenario, args.robot)
    driver = open_base(args.protocol, port, lambda d, b: holder[0].on_serial(d, b) if holder else None)
    mode = "peer" if args.listen and not args.connect else "client"
    with (
        driver,
        Bus(
            BusConfig(
                mode=mode,
                listen=tuple(args.listen),
                connect=tuple(args.connect),
                security=client_security(args.robot, args.keys),
            )
        ) as bus,
    ):
        settings = DaemonSettings(tracking_timeout_s=args.tracking_timeout, sensor_timeout_s=args.sensor_timeout)
        offset_ns = round(args.clock_offset * 1e9)
        daemon = RobotDaemon(
            scenario,
            args.robot,
            partner,
            driver,
            bus,
            CellKeys(args.cell),
            settings,
            on_fatal=on_fatal,
            wall_clock=(lambda: time.time_ns() + offset_ns) if offset_ns else time.time_ns,
        )
        holder.append(daemon)
        try:
            daemon.start()
        except DriverError as err:
            msg = f"robot {args.robot}: cannot wake the base on {args.port}: {err}"
            raise UsageError(msg) from err
        # Everything built so far (modules, scenario, the stack) lives for the whole run: out of the collector's
        # way, its full passes stay short.
        gc.freeze()
        try:
            done.wait()
        finally:
            daemon.close()
            _log.info("daemon %s: %d ticks, %d missed", args.robot, daemon.ticks, daemon.missed_ticks)
    if fatal:
        msg = f"robot {args.robot}: {fatal[0]}"
        raise UsageError(msg)
    return 0
