"""`tandem logs info FILE` and `tandem logs recover IN OUT`: run logs, whole or cut short."""

from __future__ import annotations

import argparse
from pathlib import Path

from logs.errors import NotMcapError
from logs.reader import LogScan, check_mcap, recover, scan_log
from tandem.cell.loop_stats import loop_line
from tandem.cli.options import add_json_option, emit_json, existing_file, new_file, require_file
from tandem.errors import UsageError


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `tandem logs`."""
    p = sub.add_parser("logs", help="inspect or recover MCAP run logs")
    actions = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    info = actions.add_parser("info", help="channels, counts, duration and the manifest (reads truncated files)")
    info.add_argument("file", type=existing_file, metavar="FILE")
    add_json_option(info)
    info.set_defaults(run=run_info)
    rec = actions.add_parser("recover", help="write every complete chunk of a cut-short log into a valid MCAP")
    rec.add_argument("src", type=existing_file, metavar="IN")
    rec.add_argument("dst", type=new_file, metavar="OUT", help="the file to write (never overwritten)")
    add_json_option(rec)
    rec.set_defaults(run=run_recover)


def _print(scan: LogScan) -> None:
    state = "complete" if scan.complete else f"cut short ({scan.stopped_at or 'no footer'})"
    print(f"{scan.path}: {scan.messages} messages over {scan.duration_s:.1f} s, {state}")
    for offset, reason in scan.damaged:
        print(f"  damaged, skipped: {reason} (offset {offset}); the records after it were read")
    for c in sorted(scan.channels.values(), key=lambda c: c.topic):
        print(f"  {c.messages:>8}  {c.topic}  [{c.schema}, {c.encoding}]")
    manifest = scan.metadata.get("manifest", {})
    for key in ("tandem_version", "git_revision", "backend", "seed", "speed"):
        if key in manifest:
            print(f"  manifest.{key} = {manifest[key]}")
    if "scenario" in manifest:
        print(f"  manifest.scenario = {scan.scenario_name() or '?'!r} (resolved, {len(manifest)} keys)")
    for rid, loop in scan.control_loop().items():
        print(loop_line(rid, loop, "last status"))
    rejected = scan.rejected()
    if rejected:
        print("  rejected messages: " + ", ".join(f"{who} {n}" for who, n in rejected.items()))
    for reason, by in scan.dropped().items():
        print(f"  not kept ({reason}): " + ", ".join(f"{who} {n}" for who, n in by.items()))


def _readable(path: Path) -> None:
    try:
        check_mcap(path)
    except NotMcapError as err:
        raise UsageError(str(err)) from err
    except OSError as err:
        msg = f"{path}: cannot read it ({err.strerror or err})"
        raise UsageError(msg) from err


def run_info(args: argparse.Namespace) -> int:
    """Print what the log holds."""
    require_file(args.file)
    _readable(args.file)
    scan = scan_log(args.file)
    _print(scan)
    if args.json:
        emit_json(scan.to_json())
    if scan.malformed:
        # Everything readable was printed; what was not is named, and the exit status says so.
        msg = f"{args.file}: " + "; ".join(scan.malformed)
        raise UsageError(msg)
    return 0


def run_recover(args: argparse.Namespace) -> int:
    """Copy every readable record into a new valid file."""
    require_file(args.src)
    _readable(args.src)
    try:
        scan = recover(args.src, args.dst)
    except FileExistsError as err:
        msg = f"{args.dst}: exists; not overwriting it"
        raise UsageError(msg) from err
    except OSError as err:
        msg = f"{args.dst}: cannot write it ({err.strerror or err})"
        raise UsageError(msg) from err
    skipped = f"; {len(scan.damaged)} damaged chunks skipped" if scan.damaged else ""
    print(f"{args.dst}: recovered {scan.messages} messages in {len(scan.channels)} channels from {args.src}{skipped}")
    if args.json:
        emit_json(
            {
                "src": str(args.src),
                "dst": str(args.dst),
                "messages": scan.messages,
                "complete": scan.complete,
                "damaged_chunks": [{"offset": o, "reason": r} for o, r in scan.damaged],
            }
        )
    return 0
