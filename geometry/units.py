"""Time units. Every timestamp in Tandem is an integer count of nanoseconds; the clock it counts is named where
it is produced (the cell clock carried by tracker frames, the sim clock, or the monotonic clock)."""

from __future__ import annotations

NS = 1_000_000_000
"""Nanoseconds per second."""
