"""Errors of the logs: one base, `LogError`, for a file the user gave that cannot be read or replayed."""

from __future__ import annotations


class LogError(Exception):
    """Base of every error of `logs` (the command line prints it as `tandem: error: …` and exits 2)."""


class NotMcapError(LogError, ValueError):
    """The file is not an MCAP file (empty, text, another format)."""


class ReplayError(LogError, ValueError):
    """The log cannot be replayed (no manifest, no frames …)."""
