"""`tandem inspect FILE [--rrd OUT] [--spawn]`: a run log as a Rerun recording, optionally opened in the viewer."""

from __future__ import annotations

import argparse
from pathlib import Path

from tandem.cli.options import add_json_option, emit_json, existing_file, output_file, require_file
from tandem.errors import UsageError


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `tandem inspect`."""
    p = sub.add_parser(
        "inspect", help="export a run log (whole or cut short) to a Rerun .rrd recording; --spawn opens it"
    )
    p.add_argument("file", type=existing_file, metavar="FILE", help="MCAP run log")
    p.add_argument(
        "--rrd",
        type=output_file,
        default=None,
        metavar="OUT",
        help="recording to write (default: FILE with suffix .rrd)",
    )
    p.add_argument("--spawn", action="store_true", help="open the Rerun viewer on the recording afterwards")
    add_json_option(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Export the log; print what was read; open the viewer on request."""
    require_file(args.file)
    out: Path = args.rrd if args.rrd is not None else args.file.with_suffix(".rrd")
    if out.resolve() == args.file.resolve():
        msg = f"{out}: is the input; give another --rrd"
        raise UsageError(msg)
    from logs.rerun_export import export, open_viewer  # rerun is slow to import: only when inspecting

    summary = export(args.file, out)
    state = "" if summary.complete else f" (log cut short: {summary.stopped_at or 'no footer'})"
    print(
        f"{out}: {summary.frames} tracker frames ({summary.frames_drawn} drawn), {summary.commands} wheel commands, "
        f"{summary.events} events, {summary.boxes_drawn} predicted boxes from {args.file}{state} "
        f"in {summary.seconds:.1f} s"
    )
    if summary.undecodable:
        print(f"  {summary.undecodable} messages did not decode and were left out")
    if summary.boxes_capped or summary.boxes_failed:
        print(
            f"  no predicted box for {summary.boxes_capped} planned pushes past the cap "
            f"and {summary.boxes_failed} whose bound is undefined"
        )
    if args.spawn:
        try:
            open_viewer(out)
        except FileNotFoundError as err:
            raise UsageError(str(err)) from err
    if args.json:
        emit_json(summary.to_json())
    return 0
