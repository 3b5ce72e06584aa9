"""`tandem drive --port DEV --left MM_S --right MM_S --duration S`: drive a base open-loop, report its odometry.

The bring-up check for a base: it wakes the base, holds the wheel speeds for the duration (re-sending them
every 50 ms so the driver's dead-man never trips while driving), stops it, and prints the wheel travel the
base itself reported. Try it without hardware against the emulator's standalone mode
(`sim_backend.create2_emulator.Create2Emulator().port`).
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from drivers.base import DifferentialBase, OdometrySample
from drivers.errors import DriverError, NotConnectedError, PortOpenError
from drivers.registry import DEFAULT_PROTOCOL, open_base, protocol_names
from geometry.units import NS
from tandem.cli.options import add_json_option, emit_json
from tandem.errors import UsageError

COMMAND_PERIOD_S = 0.05
"""Drive commands are re-sent this often [s], well inside the driver's 0.2 s dead-man."""

POLL_PERIOD_S = 0.01
"""The loop reads the port this often [s] (the base streams every 15 ms)."""

FIRST_FRAME_TIMEOUT_S = 1.0
"""How long to wait for the base's first sensor frame after waking it [s]."""

SETTLE_S = 0.06
"""After the stop, frames are read this long more, so the reported travel includes the last motion [s]."""


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `tandem drive`."""
    p = sub.add_parser("drive", help="drive a base at fixed wheel speeds for a while and report its odometry")
    p.add_argument("--port", required=True, metavar="DEV", help="serial device or pyserial URL, e.g. /dev/ttyUSB0")
    p.add_argument(
        "--protocol",
        default=DEFAULT_PROTOCOL,
        help=f"base protocol: {', '.join(protocol_names())} (default: {DEFAULT_PROTOCOL})",
    )
    p.add_argument(
        "--mode", choices=("safe", "full"), default="safe", help="OI mode: safe keeps the base's reflexes (default)"
    )
    p.add_argument("--left", type=float, required=True, metavar="MM_S", help="left wheel speed [mm/s]")
    p.add_argument("--right", type=float, required=True, metavar="MM_S", help="right wheel speed [mm/s]")
    p.add_argument("--duration", type=float, required=True, metavar="S", help="how long to drive [s]")
    add_json_option(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Drive, stop, and print the travel the base reported.

    Raises:
        UsageError: unknown protocol, bad numbers, a port that cannot be opened, or a base that does not stream.
    """
    if args.protocol not in protocol_names():
        msg = f"unknown --protocol {args.protocol!r}; choose from: {', '.join(protocol_names())}"
        raise UsageError(msg)
    if not (args.duration > 0.0 and math.isfinite(args.duration)):
        msg = f"--duration must be > 0 s, got {args.duration}"
        raise UsageError(msg)
    if not (math.isfinite(args.left) and math.isfinite(args.right)):
        msg = f"--left and --right must be finite mm/s, got {args.left} and {args.right}"
        raise UsageError(msg)
    base = open_base(args.protocol, args.port, mode="full" if args.mode == "full" else "safe")
    try:
        base.wake()
    except PortOpenError as err:
        msg = f"cannot open --port {err.port!r}: {err.reason}"
        raise UsageError(msg) from err
    except DriverError as err:
        base.close()
        print(f"tandem: error: {err}", file=sys.stderr)
        return 1
    with base:
        try:
            last = _first_frame(base, args.port)
            sent, last, elapsed_s = _drive_for(base, args.left / 1000.0, args.right / 1000.0, args.duration, last)
        except DriverError as err:
            print(f"tandem: error: {err}", file=sys.stderr)
            return 1
    out = {
        "left_mm": last.left_mm,
        "right_mm": last.right_mm,
        "frames": base.frames,
        "checksum_errors": base.checksum_errors,
        "sent_left_mm_s": round(sent[0] * 1000.0),
        "sent_right_mm_s": round(sent[1] * 1000.0),
        "duration_s": elapsed_s,
    }
    print(
        f"drove {args.protocol} base on {args.port} at left {out['sent_left_mm_s']} mm/s, right"
        f" {out['sent_right_mm_s']} mm/s for {elapsed_s:.2f} s: it reports left {last.left_mm:.1f} mm,"
        f" right {last.right_mm:.1f} mm ({base.frames} frames, {base.checksum_errors} checksum errors)"
    )
    if args.json:
        emit_json(out)
    return 0


def _first_frame(base: DifferentialBase, port: str) -> OdometrySample:
    """Wait for the first odometry sample, which also sets the odometry origin before the wheels move."""
    deadline = time.monotonic() + FIRST_FRAME_TIMEOUT_S
    while time.monotonic() < deadline:
        samples = base.poll()
        if not base.connected:
            raise NotConnectedError(port, base.state.value)
        if samples:
            return samples[-1]
        time.sleep(POLL_PERIOD_S / 2)
    msg = (
        f"no sensor frames from the base on {port!r} within {FIRST_FRAME_TIMEOUT_S:g} s: is it powered on, is it"
        " the right --protocol, and is the port at 115200 baud?"
    )
    raise UsageError(msg)


def _drive_for(
    base: DifferentialBase, left_m_s: float, right_m_s: float, duration_s: float, last: OdometrySample
) -> tuple[tuple[float, float], OdometrySample, float]:
    """Hold the speeds for `duration_s`, stop, read the last frames.

    Returns:
        The speeds sent [m/s], the last odometry sample, and the time from the first command to the stop [s].
    """
    clock_ns = time.monotonic_ns
    t_start = clock_ns()
    t_end = t_start + round(duration_s * NS)
    period_ns = round(COMMAND_PERIOD_S * NS)
    sent = base.drive(left_m_s, right_m_s)
    next_command = t_start + period_ns
    while (now := clock_ns()) < t_end:
        samples = base.poll()
        if samples:
            last = samples[-1]
        base.service(now)
        if now >= next_command:
            sent = base.drive(left_m_s, right_m_s)
            next_command += period_ns
        time.sleep(min(POLL_PERIOD_S, (t_end - now) / NS))
    base.stop()
    elapsed_s = (clock_ns() - t_start) / NS
    settle_end = clock_ns() + round(SETTLE_S * NS)
    while clock_ns() < settle_end:
        samples = base.poll()
        if samples:
            last = samples[-1]
        time.sleep(POLL_PERIOD_S / 2)
    return sent, last, elapsed_s
