"""The `tandem` command line.

Every command that prints results takes `--json`: one JSON object on the last line of stdout beside the
human-readable form. Bad input ends with `tandem: error: …` on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import signal
import sys
from collections.abc import Sequence

from logs.errors import LogError
from planner.errors import InfeasibleError
from tandem import __version__
from tandem.compute.process_settings import configure_process
from tandem.errors import UsageError

# Command name → its module under tandem.cli.commands, in the order `tandem --help` lists them.
COMMANDS: dict[str, str] = {
    "verify": "verify",
    "synthesize": "synthesize",
    "bounds": "bounds",
    "rollout": "rollout",
    "contact": "contact",
    "scenario": "scenario",
    "plan": "plan",
    "trials": "trials",
    "run": "run",
    "daemon": "daemon",
    "sim-cell": "sim_cell",
    "drive": "drive",
    "tracker": "tracker",
    "logs": "logs",
    "replay": "replay",
    "inspect": "inspect",
    "crosscheck": "crosscheck",
    "calibrate": "calibrate",
    "check": "check",
    "keys": "keys",
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The argument parser of every subcommand, or of command `only` alone.

    The command modules import what their commands need (numba's kernels, scipy, Zenoh): a command line that
    names its command builds that command's parser only, so `tandem verify` does not pay for `tandem run`'s
    imports (a quarter of a second).
    """
    parser = argparse.ArgumentParser(
        prog="tandem",
        description="Cooperative two-robot push manipulation with robust motion primitives.",
    )
    parser.add_argument("--version", action="version", version=f"tandem {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages to stderr")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, module in COMMANDS.items():
        if only is None or name == only:
            importlib.import_module(f"tandem.cli.commands.{module}").add_parser(sub)
    return parser


def _named_command(argv: Sequence[str]) -> str | None:
    # The first word that is not an option names the command (the top-level options take no value).
    first = next((a for a in argv if not a.startswith("-")), None)
    return first if first in COMMANDS else None


# Error classes → (how the message starts, exit status). Each package has one base (or one for requests that
# have no answer); the small modules that define them import nothing heavy, so start-up stays fast.
EXIT_CODES: tuple[tuple[type[BaseException], str, int], ...] = (
    (UsageError, "error", 2),  # tandem's own: bad input, a scenario, credentials, a bus that cannot open
    (InfeasibleError, "infeasible", 2),  # the planner's and the executor's: no path, no schedule
    (LogError, "error", 2),  # a log the user named that is not MCAP or cannot be replayed
)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the command was, unwinding as Ctrl-C does."""


def _terminated(_sig: int, _frame: object) -> None:
    raise Terminated


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `tandem` console script."""
    words = sys.argv[1:] if argv is None else list(argv)
    notes = configure_process()  # before any command imports the compiled kernels
    parser = build_parser(_named_command(words))
    args = parser.parse_args(words)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    for note in notes:
        logging.getLogger("tandem.compute.process_settings").warning("%s", note)
    if argv is None:
        # The process's own entry (not a test calling main in its process): SIGTERM unwinds like Ctrl-C, so what
        # a command started (worker processes, sessions, files) is ended and closed on the way out. Commands
        # that serve until stopped install their own handler.
        signal.signal(signal.SIGTERM, _terminated)
    try:
        return int(args.run(args))
    except Terminated:
        print("tandem: terminated (SIGTERM)", file=sys.stderr)
        return 128 + signal.SIGTERM
    except KeyboardInterrupt:
        print("tandem: interrupted", file=sys.stderr)
        return 130
    except Exception as err:
        for cls, kind, status in EXIT_CODES:
            if isinstance(err, cls):
                print(f"tandem: {kind}: {err}", file=sys.stderr)
                return status
        raise


if __name__ == "__main__":
    sys.exit(main())
