"""`tandem calibrate SCENARIO (--robot R | --part --at X Y DEG | --skew)`: measure what a cell takes on trust.

`--robot R --out FILE.toml`: the base drives the calibration pattern (docs/calibration.md) inside a free disk
about where it stands while the tracker watches; `estimator.base_calibration.fit_base` fits its wheel scales,
wheel base, marker offset and latency with their uncertainties, and `FILE.toml` is a scenario that `extends` the
input with `[calibration.R]`: the daemon's commands, the follower and the estimators then use the measured
values. `--part --at X Y DEG --out FILE.toml`: the part's marker, from the part laid at a known pose. `--skew`:
the robots' start skew against E_d (writes nothing). `--backend sim` works on the simulated cell of `--seed` (its
`[sim_cell]` errors) and prints the truth beside the result; the hardware drives are not implemented yet.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

from estimator.base_calibration import (
    PARAMETERS,
    BaseCalibration,
    Segment,
    calibration_pattern,
    calibration_spec,
    fit_base,
)
from messages.keys import PART_BODY
from messages.scenario import Scenario
from tandem.cli.options import (
    add_json_option,
    add_scenario_options,
    derived_scenario_out,
    emit_json,
    non_negative_int,
    positive_int,
    positive_number,
    progress_bar,
    require_hardware_cell,
    scenario_from_args,
    scenario_path,
    write_scenario_out,
)
from tandem.config.synthesis_file import carried_overrides, extends_reference
from tandem.errors import UsageError


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register `tandem calibrate`."""
    p = sub.add_parser("calibrate", help="fit a base's wheel scales, wheel base, marker offset and latency")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--robot", metavar="R", help="the robot to calibrate (a robot id of the scenario)")
    which.add_argument(
        "--skew",
        action="store_true",
        help="measure the cell's start skew: both robots start one straight motion, the tracker times each",
    )
    which.add_argument(
        "--part",
        action="store_true",
        help="calibrate the part's marker: the part lies at the pose --at gives (against a fixture, say)",
    )
    p.add_argument(
        "--at",
        nargs=3,
        type=float,
        metavar=("X", "Y", "DEG"),
        help="--part: where the part's drawing frame lies [m, m, deg; world]",
    )
    p.add_argument(
        "--backend",
        choices=("sim", "hardware"),
        default="sim",
        help="sim: the simulated cell of --seed, with its [sim_cell] errors (default); hardware: the cell of the "
        "scenario's [hardware] section (the robot's base on its port there, the tracker bridge it names)",
    )
    p.add_argument("--keys", type=Path, default=None, metavar="DIR", help="hardware: the cell's certificates")
    p.add_argument("--insecure", action="store_true", help="hardware: an unauthenticated bus off loopback")
    p.add_argument(
        "--repeats",
        type=positive_int,
        default=3,
        metavar="N",
        help="--robot: how many times the pattern's pieces are driven (default: 3; about 30 s each)",
    )
    p.add_argument("--seed", type=non_negative_int, default=0, metavar="S", help="simulated cell (default: 0)")
    p.add_argument(
        "--free-radius-m",
        type=positive_number,
        default=1.0,
        metavar="M",
        help="the base's disk stays within this distance of where it starts [m] (default: 1)",
    )
    p.add_argument("--out", type=Path, metavar="FILE", help="the calibrated scenario to write (not with --skew)")
    add_scenario_options(p, positional=True)
    add_json_option(p)
    p.set_defaults(run=run)


def _scenario_text(
    comments: list[str], source: Path, out: Path, carried: list[tuple[str, str]], body: str, rows: list[str]
) -> str:
    """A scenario that extends `source` with `[calibration.<body>]` (`rows`), and the `--set` values the
    measurement ran with, as dotted keys: on the simulated cell they are the cell that was measured."""
    lines = [
        *(f"# {c}" for c in comments),
        "schema_version = 1",
        f"extends = {json.dumps(extends_reference(source, out))}",
        *(["# The measurement ran with these --set values; they hold here too."] if carried else []),
        *(f"{k} = {val}" for k, val in carried),
        "",
        f"[calibration.{body}]",
        *rows,
        "",
    ]
    return "\n".join(lines)


def fragment_text(
    scenario: Scenario,
    source: Path,
    out: Path,
    robot: str,
    fit: BaseCalibration,
    how: str,
    overrides: list[tuple[str, str]],
) -> str:
    """The TOML of a scenario that extends `source` with `[calibration.<robot>]` from `fit`."""
    c = calibration_spec(robot, fit)
    s = dict(zip(PARAMETERS, fit.sigma, strict=True))
    rows = [
        f"left_scale = {c.left_scale!r}  # ± {s['left_scale']:.4f}",
        f"right_scale = {c.right_scale!r}  # ± {s['right_scale']:.4f}",
        f"wheel_base_m = {c.wheel_base_m!r}  # ± {s['wheel_base_m']:.4f}",
        f"marker_x_m = {c.marker[0]!r}  # ± {s['marker_x_m']:.4f}",
        f"marker_y_m = {c.marker[1]!r}  # ± {s['marker_y_m']:.4f}",
        f"marker_theta_deg = {math.degrees(c.marker[2])!r}  # ± {math.degrees(s['marker_theta_rad']):.3f}",
        f"latency_s = {c.latency_s!r}  # ± {s['latency_s']:.4f}",
        "# What the model still misses of this base: verify and synthesize widen E_t, E_θ, E_v to cover it.",
        f"residual_m = {c.residual_m!r}",
        f"residual_deg = {math.degrees(c.residual_rad)!r}",
        f"scale_sigma = {c.scale_sigma!r}",
    ]
    comments = [
        f"{robot} of {scenario.name}, calibrated by `tandem calibrate` ({how}): {fit.samples} tracker poses,",
        f"residuals {1e3 * fit.residual_m:.1f} mm, {math.degrees(fit.residual_rad):.2f}° RMS; 1σ after each value.",
    ]
    return _scenario_text(comments, source, out, overrides, robot, rows)


def _shown(name: str, value: float) -> str:
    if name == "marker_theta_rad":
        return f"{math.degrees(value):+9.3f}°"
    if name == "latency_s":
        return f"{1e3 * value:8.1f} ms"
    if name.endswith("_m"):
        return f"{1e3 * value:8.1f} mm"
    return f"{value:9.4f}"


def run(args: argparse.Namespace) -> int:
    """Drive, fit, write the calibrated scenario, print the table (or the JSON object)."""
    scenario = scenario_from_args(args)
    source = scenario_path(args)
    if args.skew:
        return _skew(args, scenario)
    if args.out is None:
        raise UsageError("--out FILE: where to write the calibrated scenario (needed but with --skew)")
    if args.part:
        return _part(args, scenario, source)
    if args.at is not None:
        raise UsageError("--at: only with --part (a robot calibrates from where it stands)")
    if args.robot not in scenario.robot_ids:
        msg = f"--robot {args.robot}: not a robot of {scenario.name} (its robots: {', '.join(scenario.robot_ids)})"
        raise UsageError(msg)
    out: Path = args.out
    carried = _writable(args, source, scenario)
    try:
        pattern = calibration_pattern(
            args.free_radius_m, scenario.robot.radius_m, scenario.base.wheel_base_m, repeats=args.repeats
        )
    except ValueError as err:
        raise UsageError(f"--free-radius-m {args.free_radius_m:g}: {err}") from err
    if args.backend == "hardware":
        return _robot_on_hardware(args, scenario, source, out, pattern, carried)
    from tandem.lockstep.calibration_drive import drive_pattern

    started = time.perf_counter()
    drive = drive_pattern(scenario, args.robot, pattern, args.seed)
    fit = fit_base(drive.recording, scenario.base.wheel_base_m, scenario.base.wheel_accel_max_m_s2)
    wall = time.perf_counter() - started
    how = f"simulated cell, seed {args.seed}"
    text = fragment_text(scenario, source, out, args.robot, fit, how, carried)
    write_scenario_out(out, text)
    truth = drive.truth_parameters(scenario.robot_ids.index(args.robot))
    record = fit.to_json()
    if args.json:
        emit_json(
            {
                "scenario": scenario.name,
                "robot": args.robot,
                "backend": args.backend,
                "seed": args.seed,
                "out": str(out),
                "drive_s": float(drive.recording.command_t_s[-1]),
                "farthest_m": drive.farthest_m,
                "wall_s": wall,
                "fit": record,
                "truth": {n: (math.degrees(v) if n.endswith("_rad") else v) for n, v in truth.items()},
            }
        )
        return 0
    print(
        f"Calibration: {args.robot} of {scenario.name} ({how}), {drive.recording.command_t_s[-1]:.0f} s drive, "
        f"{fit.samples} tracker poses, {wall:.1f} s → {out}"
    )
    print(f"{'parameter':>18} {'fitted':>11} {'± 1σ':>11} {'truth':>11} {'error':>11}")
    for i, name in enumerate(PARAMETERS):
        miss = fit.values[i] - truth[name]
        print(
            f"{name:>18} {_shown(name, fit.values[i]):>11} {_shown(name, fit.sigma[i]):>11} "
            f"{_shown(name, truth[name]):>11} {_shown(name, miss):>11}"
        )
    print(
        f"residuals {1e3 * fit.residual_m:.1f} mm, {math.degrees(fit.residual_rad):.2f}° RMS; the base stayed within "
        f"{drive.farthest_m:.2f} m of its start; converged: {'yes' if fit.converged else 'NO'}"
    )
    return 0


def _robot_on_hardware(
    args: argparse.Namespace,
    scenario: Scenario,
    source: Path,
    out: Path,
    pattern: list[Segment],
    carried: list[tuple[str, str]],
) -> int:
    """`--robot R --backend hardware`: drive the real base on its port, fit, write; no truth to compare with."""
    from tandem.run.calibration_hw import CalibrationAbortedError, drive_base, hardware_bus

    started = time.perf_counter()
    try:
        with (
            hardware_bus(scenario, args.keys, args.insecure) as (bus, keys),
            progress_bar(len(pattern), f"{args.robot} calibration drive", enabled=not args.json) as progress,
        ):
            drive = drive_base(scenario, args.robot, pattern, bus, keys, args.free_radius_m, progress=progress)
    except (ValueError, CalibrationAbortedError) as err:
        raise UsageError(f"--robot {args.robot}: {err}") from err
    fit = fit_base(drive.recording, scenario.base.wheel_base_m, scenario.base.wheel_accel_max_m_s2)
    wall = time.perf_counter() - started
    assert scenario.hardware is not None
    how = f"cell {scenario.hardware.cell!r}, {time.strftime('%Y-%m-%d %H:%M', time.gmtime())} UTC"
    write_scenario_out(out, fragment_text(scenario, source, out, args.robot, fit, how, carried))
    duration = float(drive.recording.command_t_s[-1])
    if args.json:
        emit_json(
            {
                "scenario": scenario.name,
                "robot": args.robot,
                "backend": args.backend,
                "out": str(out),
                "drive_s": duration,
                "farthest_m": drive.farthest_m,
                "wall_s": wall,
                "fit": fit.to_json(),
            }
        )
        return 0
    print(
        f"Calibration: {args.robot} of {scenario.name} ({how}), {duration:.0f} s drive, {fit.samples} tracker "
        f"poses → {out}"
    )
    print(f"{'parameter':>18} {'fitted':>11} {'± 1σ':>11}")
    for i, name in enumerate(PARAMETERS):
        print(f"{name:>18} {_shown(name, fit.values[i]):>11} {_shown(name, fit.sigma[i]):>11}")
    print(
        f"residuals {1e3 * fit.residual_m:.1f} mm, {math.degrees(fit.residual_rad):.2f}° RMS; the base stayed within "
        f"{drive.farthest_m:.2f} m of its start; converged: {'yes' if fit.converged else 'NO'}"
    )
    return 0


def _part(args: argparse.Namespace, scenario: Scenario, source: Path) -> int:
    """`--part`: the part's marker from the part held at a known pose (docs/calibration.md)."""
    if args.at is None or not all(math.isfinite(v) for v in args.at):
        raise UsageError("--part: give where the part lies, --at X Y DEG (finite numbers)")
    out: Path = args.out
    carried = _writable(args, source, scenario)
    from estimator.base_calibration import part_marker

    at = (args.at[0], args.at[1], math.radians(args.at[2]))
    if args.backend == "hardware":
        from tandem.run.calibration_hw import CalibrationAbortedError, hardware_bus, sight_part_on_bus

        try:
            with hardware_bus(scenario, args.keys, args.insecure) as (bus, keys):
                sensed, frames = sight_part_on_bus(bus, keys)
        except (ValueError, CalibrationAbortedError) as err:
            raise UsageError(f"--part: {err}") from err
        truth = None
        assert scenario.hardware is not None
        where = f"cell {scenario.hardware.cell!r}"
    else:
        from tandem.lockstep.calibration_drive import sight_part

        seen = sight_part(scenario, at, args.seed)
        sensed, frames, truth = seen.sensed, seen.frames, seen.truth
        where = f"simulated cell, seed {args.seed}"
    mx, my, mth = part_marker(at, sensed)
    comments = [
        f"The part's marker of {scenario.name}, calibrated by `tandem calibrate --part` ({where}): {frames} tracker"
        f" poses of the part at {args.at[0]:g}, {args.at[1]:g}, {args.at[2]:g}°."
    ]
    rows = [f"marker_x_m = {mx!r}", f"marker_y_m = {my!r}", f"marker_theta_deg = {math.degrees(mth)!r}"]
    write_scenario_out(out, _scenario_text(comments, source, out, carried, PART_BODY, rows))
    if truth is None:
        if args.json:
            emit_json(
                {
                    "scenario": scenario.name,
                    "body": "part",
                    "backend": args.backend,
                    "out": str(out),
                    "frames": frames,
                    "marker": [mx, my, math.degrees(mth)],
                }
            )
        else:
            print(f"Calibration: the part's marker of {scenario.name} ({frames} tracker poses) → {out}")
            print(f"  fitted x {1e3 * mx:+.1f} mm, y {1e3 * my:+.1f} mm, θ {math.degrees(mth):+.2f}°")
        return 0
    if args.json:
        emit_json(
            {
                "scenario": scenario.name,
                "body": "part",
                "backend": args.backend,
                "seed": args.seed,
                "out": str(out),
                "frames": frames,
                "marker": [mx, my, math.degrees(mth)],
                "truth": [truth[0], truth[1], math.degrees(truth[2])],
            }
        )
        return 0
    print(f"Calibration: the part's marker of {scenario.name} ({frames} tracker poses) → {out}")
    print(f"  fitted x {1e3 * mx:+.1f} mm, y {1e3 * my:+.1f} mm, θ {math.degrees(mth):+.2f}°")
    print(f"  truth  x {1e3 * truth[0]:+.1f} mm, y {1e3 * truth[1]:+.1f} mm, θ {math.degrees(truth[2]):+.2f}°")
    return 0


def _writable(args: argparse.Namespace, source: Path, scenario: Scenario) -> list[tuple[str, str]]:
    """The checks before a calibration that writes a scenario: `--out`, the `--set` values it will carry (as
    dotted keys), and the backend's options (a hardware cell needs `[hardware]`; `--keys`, `--insecure` are
    hardware's)."""
    derived_scenario_out(args.out, source, "calibrated")
    try:
        carried = carried_overrides(args.overrides)
    except ValueError as err:
        raise UsageError(str(err)) from err
    _backend_options(args, scenario)
    return carried


def _backend_options(args: argparse.Namespace, scenario: Scenario) -> None:
    """`--keys`/`--insecure` only with `--backend hardware`, which needs a `[hardware]` section and a bus it can
    secure (refused before anything starts, as `tandem run` does).

    Raises:
        UsageError: the options do not fit the backend.
    """
    if args.backend != "hardware":
        if args.keys is not None or args.insecure:
            raise UsageError("--keys and --insecure are for --backend hardware")
        return
    require_hardware_cell(scenario_path(args), scenario, args.keys, args.insecure)


def _skew(args: argparse.Namespace, scenario: Scenario) -> int:
    """`--skew`: how far apart the robots start a common motion, against the E_d the model allows for it."""
    if args.out is not None or args.at is not None:
        raise UsageError("--skew measures and reports; it writes no scenario and takes no --out or --at")
    _backend_options(args, scenario)
    if args.backend == "hardware":
        from tandem.run.calibration_hw import CalibrationAbortedError, measure_skew

        try:
            measured = measure_skew(scenario, scenario_path(args), args.overrides, args.keys, args.insecure)
        except CalibrationAbortedError as err:
            raise UsageError(f"--skew: {err}") from err
        skew, commands = measured.skew, measured.command_onsets_s
        assert scenario.hardware is not None
        where = f"cell {scenario.hardware.cell!r}"
    else:
        from tandem.lockstep.tracking_check import start_skew

        skew = start_skew(scenario, args.seed)
        where = f"simulated cell, seed {args.seed}"
        commands = {}
    e_d = scenario.errors.E_d_m
    ok = skew.lead_m <= e_d
    if args.json:
        emit_json(
            {
                "scenario": scenario.name,
                "backend": args.backend,
                "seed": args.seed if args.backend == "sim" else None,
                "onsets_ms": [1e3 * t for t in skew.onsets_s],
                "skew_ms": 1e3 * skew.skew_s,
                "speed_m_s": skew.speed_m_s,
                "lead_m": skew.lead_m,
                "E_d_m": e_d,
                "within_E_d": ok,
                "command_onsets_ms": {r: None if t is None else 1e3 * t for r, t in commands.items()} or None,
            }
        )
    else:
        r1, r2 = scenario.robot_ids
        print(
            f"Start skew of {scenario.name} ({where}): {r1} began "
            f"{1e3 * skew.onsets_s[0]:.0f} ms, {r2} {1e3 * skew.onsets_s[1]:.0f} ms after the common start: skew "
            f"{1e3 * skew.skew_s:.0f} ms, a lead of {1e3 * skew.lead_m:.1f} mm at {skew.speed_m_s:g} m/s, "
            + ("within" if ok else "BEYOND")
            + f" the model's E_d = {1e3 * e_d:g} mm"
        )
        if commands:
            sent = ", ".join(f"{r} {'none' if t is None else f'{1e3 * t:+.0f} ms'}" for r, t in commands.items())
            print(f"  first moving command of each daemon, after the motion was due: {sent}")
    return 0 if ok else 1
