"""The runtime's errors: one base, `TandemError`, and the kinds the command line tells apart.

Every error `tandem` raises on purpose derives from `TandemError`. `UsageError` is input the user must fix
(a bad argument, a file that cannot be used, credentials that do not fit): the command line prints it as
`tandem: error: …` and exits 2. The CLI maps these classes, never names, to exit codes (`tandem.cli.main`).
"""

from __future__ import annotations


class TandemError(Exception):
    """Base of every error of the runtime (`tandem`)."""


class UsageError(TandemError):
    """Bad input the user must fix: a missing file, a bad argument (the CLI prints it and exits 2)."""


class InputError(UsageError, ValueError):
    """A file of outside input (a scenario, a contact configuration) that cannot be used; the message names the
    file, the line, the field, what was expected and what was found."""
