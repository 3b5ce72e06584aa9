"""`tandem replay FILE [--rate R]` and `tandem replay FILE --check`: a recorded run, again."""

from __future__ import annotations

import argparse
import sys

from logs.errors import ReplayError
from logs.replay import check, load_run, republish
from messages.scenario import HardwareSpec, field_default
from tandem.bus.session import Bus, BusConfig
from tandem.cli.options import add_json_option, emit_json, endpoint, existing_file, positive_number, require_file
from tandem.errors import UsageError


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `tandem replay`."""
    p = sub.add_parser("replay", help="re-publish a recorded run on Zenoh, or re-execute and compare it (--check)")
    p.add_argument("file", type=existing_file, metavar="FILE")
    p.add_argument("--rate", type=positive_number, default=1.0, help="replay R times faster than recorded (default: 1)")
    p.add_argument("--check", action="store_true", help="re-execute estimator and executor; compare every command")
    p.add_argument(
        "--listen",
        action="append",
        type=endpoint,
        default=[],
        metavar="ENDPOINT",
        help=f"Zenoh endpoint to listen on as the router (default: {', '.join(field_default(HardwareSpec, 'listen'))}"
        " unless --connect is given)",
    )
    p.add_argument(
        "--connect", action="append", type=endpoint, default=[], metavar="ENDPOINT", help="Zenoh endpoint to join"
    )
    p.add_argument(
        "--insecure",
        action="store_true",
        help="allow --listen (or --foxglove) off loopback: anyone who reaches it gets the run (an isolated network)",
    )
    p.add_argument(
        "--foxglove",
        default=None,
        metavar="[HOST:]PORT",
        help="serve the re-published run live to Foxglove (ws://HOST:PORT; loopback unless HOST says otherwise)",
    )
    add_json_option(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Re-publish, or check; exit 1 on any divergence."""
    require_file(args.file)
    try:
        if args.check:
            result = check(load_run(args.file))
            out = result.to_json()
            first = out["first_divergence"]
            print(
                f"{args.file}: {result.ticks} ticks re-executed, {result.diverged} diverged"
                f"{'' if first is None else f' (first: {first})'}; {result.missing_inputs} without inputs; "
                f"{result.recorded_s:.1f} recorded s in {result.wall_s:.2f} s"
            )
            if args.json:
                emit_json(out)
            return 0 if result.diverged == 0 and result.ticks > 0 else 1
        # Alone, the replay is the cell's router: it listens where a coordinator's router does by default.
        listen = tuple(args.listen) or (() if args.connect else field_default(HardwareSpec, "listen"))
        mode = "client" if args.connect and not args.listen else "router"
        if mode == "router":
            from tandem.bus.security import check_listen  # its SecurityError exits 2 like bad input (tandem.cli)

            check_listen(listen, False, args.insecure, "Re-publish on loopback (the default)")
        from tandem.cli.commands.run import foxglove_address

        view = foxglove_address(args.foxglove, args.insecure)
        with Bus(BusConfig(mode=mode, listen=listen, connect=tuple(args.connect), block=True)) as bus:
            fox = None
            if view is not None:
                from logs.replay import recorded_scenario
                from tandem.run.foxglove_live import FoxgloveTap

                fox = FoxgloveTap(view[0], view[1], recorded_scenario(args.file)[0])
                print(f"Foxglove: ws://{fox.host}:{fox.port} (Open connection → Foxglove WebSocket)", file=sys.stderr)
                fox.attach(bus, None)
            try:
                sent = republish(args.file, bus.publish_raw, args.rate)
            finally:
                if fox is not None:
                    fox.close()
    except ReplayError as err:
        raise UsageError(str(err)) from err
    print(f"{args.file}: {sent} messages re-published at {args.rate:g}x")
    if args.json:
        emit_json({"messages": sent, "rate": args.rate})
    return 0
