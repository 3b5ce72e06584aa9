"""`tandem tracker --system TYPE --host HOST --bodies part=NAME,r1=NAME,r2=NAME`: the tracker bridge."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from types import FrameType

from drivers.mocap import MocapSource, parse_bodies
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
    p.add_argument("--system", required=True, help="motioncapture type: vicon, optitrack, qualisys, vrpn, mock …")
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


def run(args: argparse.Namespace) -> int:
    """Publish frames until SIGTERM, Ctrl-C or `--frames`; print the counters."""
    if not args.connect:
        msg = "give --connect ENDPOINT (the coordinator's router)"
        raise UsageError(msg)
    config = {"hostname": args.host, **dict(args.option)}
    try:
        source = MocapSource(args.system, config, args.bodies)
    except ConnectionError as err:
        raise UsageError(str(err)) from err
    keys = CellKeys(args.cell)
    done = threading.Event()

    def on_signal(_sig: int, _frame: FrameType | None) -> None:
        done.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    die_with_parent()  # a SIGKILLed `tandem run` still ends its tracker bridge
    with Bus(
        BusConfig(mode="client", connect=tuple(args.connect), security=client_security("tracker", args.keys))
    ) as bus:
        bus.declare_token(keys.tracker_alive)
        while not done.is_set() and (args.frames is None or source.seq < args.frames):
            frame, events = source.next_frame()
            for e in events:
                print(f"tracker: {e.kind}: {e.detail}", file=sys.stderr)
                bus.publish(keys.events_from(TRACKER), e)
            bus.publish(keys.tracker_frame, frame)
    out = {"frames": source.seq, "missing": source.missing}
    print(f"tracker: {source.seq} frames published; missing body-frames {source.missing}")
    if args.json:
        emit_json(out)
    return 0
