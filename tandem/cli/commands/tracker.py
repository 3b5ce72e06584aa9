"""`tandem tracker --system TYPE --host HOST --bodies part=NAME,r1=NAME,r2=NAME`: the tracker bridge."""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
import threading
from types import FrameType
from typing import TYPE_CHECKING

from drivers.mocap import MocapSource, parse_bodies

if TYPE_CHECKING:
    from drivers.ros2.tracker import Ros2PoseSource
from messages.freshness import new_session
from messages.keys import TRACKER, CellKeys
from messages.scenario import HardwareTrackerSpec, field_default
from tandem.bus.session import Bus, BusConfig, client_security
from tandem.cell.lifetime import die_with_parent
from tandem.cli.options import (
    add_cell_option,
    add_json_option,
    add_keys_option,
    emit_json,
    endpoint,
    key_value,
    positive_int,
)
from tandem.errors import UsageError


def bodies_map(text: str) -> dict[str, str]:
    """An argparse type: `part=NAME,r1=NAME,r2=NAME` (`drivers.mocap.parse_bodies`).

    Raises:
        argparse.ArgumentTypeError: malformed text, naming the item that is wrong.
    """
    try:
        return parse_bodies(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from err


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `tandem tracker`."""
    p = sub.add_parser("tracker", help="publish a motion-capture system's rigid bodies as tracker frames")
    host = field_default(HardwareTrackerSpec, "host")
    p.add_argument(
        "--system",
        required=True,
        help="motioncapture type: vicon, optitrack, qualisys, vrpn, mock …; or ros2 (poses from a ROS 2 graph)",
    )
    p.add_argument("--host", default=host, help=f"tracker host name or address (default: {host})")
    p.add_argument(
        "--bodies",
        type=bodies_map,
        required=True,
        help="cell body = tracker body, e.g. part=lshape,r1=robot1,r2=robot2",
    )
    p.add_argument(
        "--option",
        action="append",
        type=key_value,
        default=[],
        metavar="KEY=VALUE",
        help="extra motioncapture setting, e.g. rigid_bodies='lshape(1,2,0,1,0,0,0)' for the mock (repeatable)",
    )
    add_keys_option(p)
    add_cell_option(p)
    p.add_argument(
        "--connect", action="append", type=endpoint, default=[], metavar="ENDPOINT", help="Zenoh router endpoint"
    )
    p.add_argument(
        "--frames",
        type=positive_int,
        default=None,
        help="stop after this many frames (default: run until stopped)",
    )
    add_json_option(p)
    p.set_defaults(run=run)


ROS2_OPTIONS = ("source", "dialect", "domain", "topic", "world", "rate_hz", "clock")
"""`--option` keys of `--system ros2` (drivers.ros2.tracker)."""


def ros2_source(host: str, bodies: dict[str, str], options: dict[str, str]) -> Ros2PoseSource:
    """`--system ros2`: `--host` is the ROS 2 graph's Zenoh router (`tcp/HOST:PORT`, or a host name for port
    7447), the bodies name topics (`source=pose`), rigid bodies (`named`) or child frames (`tf`).

    Raises:
        UsageError: an unknown option or a bad value.
        ConnectionError: no router answered.
    """
    from drivers.ros2.tracker import Ros2PoseSource

    unknown = sorted(set(options) - set(ROS2_OPTIONS))
    if unknown:
        msg = f"--option {unknown[0]}: --system ros2 takes {', '.join(ROS2_OPTIONS)}"
        raise UsageError(msg)
    connect = host if "/" in host else f"tcp/{host}:7447"
    try:
        return Ros2PoseSource(
            connect,
            bodies,
            source=options.get("source", "pose"),
            dialect=options.get("dialect", "rmw_zenoh"),
            domain=int(options.get("domain", "0")),
            topic=options.get("topic", "/poses"),
            world=options.get("world", "world"),
            rate_hz=float(options.get("rate_hz", "100")),
            clock=options.get("clock", "arrival"),
        )
    except ValueError as err:
        raise UsageError(f"--system ros2: {err}") from err


def run(args: argparse.Namespace) -> int:
    """Publish frames until SIGTERM, Ctrl-C or `--frames`; print the counters."""
    if not args.connect:
        msg = "give --connect ENDPOINT (the coordinator's router)"
        raise UsageError(msg)
    source: MocapSource | Ros2PoseSource
    try:
        if args.system == "ros2":
            source = ros2_source(args.host, args.bodies, dict(args.option))
        else:
            source = MocapSource(args.system, {"hostname": args.host, **dict(args.option)}, args.bodies)
    except ConnectionError as err:
        raise UsageError(str(err)) from err
    keys = CellKeys(args.cell)
    done = threading.Event()

    def on_signal(_sig: int, _frame: FrameType | None) -> None:
        done.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    die_with_parent()  # a SIGKILLed `tandem run` still ends its tracker bridge
    try:
        with Bus(
            BusConfig(mode="client", connect=tuple(args.connect), security=client_security("tracker", args.keys))
        ) as bus:
            bus.declare_token(keys.tracker_alive)
            session = new_session()  # receivers refuse frames of this bridge they already had, and earlier runs'
            while not done.is_set() and (args.frames is None or source.seq < args.frames):
                frame, events = source.next_frame()
                for e in events:
                    print(f"tracker: {e.kind}: {e.detail}", file=sys.stderr)
                    bus.publish(keys.events_from(TRACKER), e)
                if frame is not None:  # a ROS 2 source on its stamps' clock: no capture came in a while
                    bus.publish(keys.tracker_frame, dataclasses.replace(frame, session=session))
    finally:
        source.close()
    out = {"frames": source.seq, "missing": source.missing}
    print(f"tracker: {source.seq} frames published; missing body-frames {source.missing}")
    if args.json:
        emit_json(out)
    return 0
