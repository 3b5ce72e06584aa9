"""`tandem logs info FILE` and `tandem logs recover IN OUT`: run logs, whole or cut short."""

from __future__ import annotations

import argparse

from logs.reader import LogScan, recover, scan_log
from tandem.cli_common import UsageError, add_json_option, emit_json, existing_file, new_file, require_file
from tandem.loop_stats import loop_line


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
    for c in sorted(scan.channels.values(), key=lambda c: c.topic):
        print(f"  {c.messages:>8}  {c.topic}  [{c.schema}, {c.encoding}]")
    manifest = scan.metadata.get("manifest", {})
    for key in ("tandem_version", "git_revision", "backend", "seed", "speed"):
        if key in manifest:
            print(f"  manifest.{key} = {manifest[key]}")
    if "scenario" in manifest:
        print(f"  manifest.scenario = {manifest['scenario'].get('name', '?')!r} (resolved, {len(manifest)} keys)")
    for rid, loop in scan.control_loop().items():
        print(loop_line(rid, loop, "last status"))


def run_info(args: argparse.Namespace) -> int:
    """Print what the log holds."""
    require_file(args.file)
    scan = scan_log(args.file)
    _print(scan)
    if args.json:
        emit_json(scan.to_json())
    return 0


def run_recover(args: argparse.Namespace) -> int:
    """Copy every readable record into a new valid file."""
    require_file(args.src)
    try:
        scan = recover(args.src, args.dst)
    except FileExistsError as err:
        msg = f"{args.dst}: exists; not overwriting it"
        raise UsageError(msg) from err
    print(f"{args.dst}: recovered {scan.messages} messages in {len(scan.channels)} channels from {args.src}")
    if args.json:
        emit_json({"src": str(args.src), "dst": str(args.dst), "messages": scan.messages, "complete": scan.complete})
    return 0
