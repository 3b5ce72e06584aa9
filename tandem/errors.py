"""The runtime's error base: what any layer of `tandem` raises for input the user must fix."""

from __future__ import annotations


class UsageError(Exception):
    """Bad input the user must fix: a missing file, a bad argument (the CLI prints it and exits 2)."""
