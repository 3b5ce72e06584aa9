"""`tandem keys DIR [--host H ...] [--identity ID ...] [--days N] [--force]`: a hardware cell's certificates.

One certificate authority and one certificate per process (`tandem.bus.certificates`); `tandem run --backend hardware
--keys DIR` then runs the bus over mutual TLS, and a process started by hand (a daemon on a robot, the tracker
bridge on another machine) connects with `--keys DIR`. Copy each machine only the files it needs: `ca.pem`, and
its own identity's `.pem` and `.key`; keep `ca.key` off the cell.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from tandem.cli.options import add_json_option, emit_json, positive_int
from tandem.errors import UsageError


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `tandem keys`."""
    p = sub.add_parser("keys", help="make a hardware cell's certificate authority and per-process certificates")
    p.add_argument("directory", type=Path, metavar="DIR", help="where to write them (made 0700)")
    p.add_argument(
        "--host",
        action="append",
        default=[],
        metavar="HOST",
        help="an address or name the cell's processes reach each other at, besides 127.0.0.1 (repeatable)",
    )
    p.add_argument(
        "--identity",
        action="append",
        default=None,
        metavar="ID",
        help="make certificates for these identities only (default: every identity of a cell; repeatable)",
    )
    p.add_argument("--days", type=positive_int, default=365, help="validity [days] (default: 365)")
    p.add_argument("--force", action="store_true", help="replace existing files in DIR")
    add_json_option(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Write the files; print what was made."""
    from tandem.bus.certificates import make_cell_keys
    from tandem.bus.security import IDENTITIES  # SecurityError (a file exists, …) exits 2 like bad input

    identities = tuple(args.identity) if args.identity else IDENTITIES
    unknown = [i for i in identities if i not in IDENTITIES]
    if unknown:
        msg = f"unknown identity {unknown[0]!r}; a cell's identities are {', '.join(IDENTITIES)}"
        raise UsageError(msg)
    try:
        made = make_cell_keys(args.directory, identities, args.host, args.days, args.force)
    except OSError as err:
        msg = f"{args.directory}: cannot write the keys ({err.strerror or err})"
        raise UsageError(msg) from err
    files = ["ca.pem", "ca.key", *(f"{i}.{ext}" for i in made.identities for ext in ("pem", "key"))]
    if args.json:
        emit_json(
            {
                "directory": str(made.directory),
                "identities": list(made.identities),
                "hosts": ["127.0.0.1", "localhost", *made.hosts],
                "not_after": made.not_after.isoformat(),
                "files": files,
            }
        )
    else:
        print(
            f"{made.directory}: a certificate authority and {len(made.identities)} certificates, valid until "
            f"{made.not_after:%Y-%m-%d}"
        )
        print(
            f"  identities: {', '.join(made.identities)}; reachable at 127.0.0.1, localhost"
            + "".join(f", {h}" for h in made.hosts)
        )
        print("  keep ca.key off the cell's machines; give each machine ca.pem and its own <identity>.pem/.key")
    return 0
