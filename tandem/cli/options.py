"""Shared pieces of the `tandem` subcommands: scenario options, argument checks, output, errors, progress bars.

Arguments are checked while the command line is parsed (the `type=` functions here), so a bad value ends with
argparse's usage message and exit status 2 before a command starts any work.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Any, TextIO

from messages.keys import CellKeys
from messages.scenario import PrimitiveSpec, Scenario
from tandem.config.rules import count_problem, shortened
from tandem.config.scenario_file import load_scenario, parse_override
from tandem.config.shipped import resolve_scenario, shipped_names
from tandem.errors import UsageError

DEFAULT_SCENARIO = "l_shape"
"""The reference scenario: the default of every command that does not need a task."""
TASK_SCENARIO = "assembly"
"""The reference task (`tandem run`'s default; `plan` and `trials` ask for theirs)."""
SIM_CELL = "sim"
"""The cell name (key prefix `tandem/<cell>/`) of the runtime's processes when none is given."""

_POSITIONAL = "SCENARIO"
_OPTION = "--scenario"
_GIVEN = "_scenario_given"  # namespace attribute: {form: file} of the forms given so far
_ABSENT = object()  # the positional's value when it is not on the command line


def _same_file(a: str, b: str) -> bool:
    return resolve_scenario(a).resolve() == resolve_scenario(b).resolve()


class _ScenarioAction(argparse.Action):
    """Stores the scenario file given as `--scenario FILE` or as the positional SCENARIO (same dest).

    Both forms may be given when they name the same file; two different files, a file that does not exist,
    or (when there is no default) neither form are usage errors.
    """

    def __init__(self, *args: Any, needed: bool = False, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.needed = needed

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: str | Sequence[Any] | None,
        option_string: str | None = None,
    ) -> None:
        given: dict[str, str] = dict(getattr(namespace, _GIVEN, {}))
        if values is _ABSENT:
            # argparse calls an absent optional positional once, after the options it follows, so by now every
            # --scenario has been seen (scenario_from_args checks again in case that ever changes).
            if self.needed and not given:
                parser.error(f"a scenario is needed: give it as {_POSITIONAL} or as {_OPTION} FILE")
            return
        assert isinstance(values, str)
        form = _OPTION if option_string else _POSITIONAL
        if not resolve_scenario(values).is_file():
            parser.error(
                f"argument {form}: {values}: expected a readable TOML file or the name of a shipped scenario "
                f"({', '.join(shipped_names())}), found no such file"
            )
        other = given.get(_POSITIONAL if option_string else _OPTION)
        if other is not None and not _same_file(other, values):
            first, second = (other, values) if option_string else (values, other)
            parser.error(
                f"two different scenarios: {_POSITIONAL} {first} and {_OPTION} {second}; give one (or the same file)"
            )
        given[form] = values
        setattr(namespace, _GIVEN, given)
        setattr(namespace, self.dest, values)


def add_scenario_options(
    parser: argparse.ArgumentParser,
    *,
    positional: bool = False,
    default: str | None = DEFAULT_SCENARIO,
    set_example: str = "phi.t_max_N=6",
) -> None:
    """The scenario a command reads: `--scenario FILE`, optionally the positional SCENARIO, and `--set`.

    Every scenario-reading command calls this once, so `--scenario FILE` means the same everywhere. The result
    is `args.scenario` (the file as given, or `default`) and `args.overrides` (the `--set` texts).

    Args:
        parser: the command's parser.
        positional: also accept the file as a positional SCENARIO (an alias of `--scenario`; giving both is
            allowed only when they name the same file).
        default: the file when none is given; None: one is needed (a usage error without it).
        set_example: the `--set` example in the help.
    """
    needed = default is None
    where = "needed" if needed else f"default: {default}"
    also = f"; or give it as {_POSITIONAL}" if positional else ""
    parser.add_argument(
        _OPTION,
        dest="scenario",
        action=_ScenarioAction,
        default=default,
        required=needed and not positional,
        metavar="FILE",
        help=f"scenario TOML file or shipped scenario name ({where}{also})",
    )
    if positional:
        parser.add_argument(
            "scenario",
            nargs="?",
            action=_ScenarioAction,
            needed=needed,
            default=_ABSENT,
            metavar=_POSITIONAL,
            help=f"scenario TOML file or shipped scenario name, the same as {_OPTION} FILE",
        )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        type=override,
        default=[],
        metavar="KEY.PATH=VALUE",
        help=f"override a scenario value, e.g. --set {set_example} (repeatable)",
    )


def override(text: str) -> str:
    """An argparse type: a `--set` text of the form KEY.PATH=VALUE (returned as given).

    Raises:
        argparse.ArgumentTypeError: no '=' or an empty key.
    """
    try:
        parse_override(text)
    except ValueError as err:
        # A value too deeply nested to parse says so; anything else is the wrong shape.
        reason = (
            str(err) if isinstance(err.__cause__, RecursionError) else "expected KEY.PATH=VALUE (e.g. phi.t_max_N=6)"
        )
        msg = f"{reason}, found {shortened(text)!r}"
        raise argparse.ArgumentTypeError(msg) from err
    return text


def int_at_least(lo: int, most: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer ≥ `lo` (and ≤ `most`)."""

    def check(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = lo - 1
        if value < lo:
            msg = f"expected an integer ≥ {lo}, found {text!r}"
            raise argparse.ArgumentTypeError(msg)
        if most is not None and value > most:
            msg = f"expected at most {most:,}, found {value:,}"
            raise argparse.ArgumentTypeError(msg)
        return value

    check.__name__ = f"integer ≥ {lo}"
    return check


positive_int = int_at_least(1)
"""An argparse type: a count (samples, trials, runs, jobs, frames): an integer ≥ 1."""


def sample_count(text: str) -> int:
    """An argparse type: a count of Monte Carlo samples, trials or runs (1 to `rules.MAX_SAMPLES`)."""
    value = positive_int(text)
    problem = count_problem(value)
    if problem is not None:
        raise argparse.ArgumentTypeError(problem)
    return value


sample_count.__name__ = "sample count"

non_negative_int = int_at_least(0)
"""An argparse type: an integer ≥ 0, e.g. a random seed (numpy's SeedSequence takes no negative one)."""


def positive_number(text: str) -> float:
    """An argparse type: a finite number > 0.

    Raises:
        argparse.ArgumentTypeError: anything else.
    """
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0.0):
        msg = f"expected a number > 0, found {text!r}"
        raise argparse.ArgumentTypeError(msg)
    return value


def positive_number_at_most(most: float) -> Callable[[str], float]:
    """An argparse type: a finite number > 0 and ≤ `most`."""

    def check(text: str) -> float:
        value = positive_number(text)
        if value > most:
            msg = f"expected a number ≤ {most:g}, found {text!r}"
            raise argparse.ArgumentTypeError(msg)
        return value

    check.__name__ = f"number in (0, {most:g}]"
    return check


def add_keys_option(parser: argparse.ArgumentParser) -> None:
    """`--keys DIR`: the cell's certificates (`tandem keys`); this process connects with its identity's."""
    parser.add_argument(
        "--keys",
        type=Path,
        default=None,
        metavar="DIR",
        help="the cell's certificates (`tandem keys DIR`): connect over tls/ with this process's identity",
    )


def add_cell_option(parser: argparse.ArgumentParser, help_text: str | None = None) -> None:
    """`--cell NAME`: the cell whose keys (`tandem/<cell>/…`) a process uses, checked as it parses."""
    parser.add_argument(
        "--cell",
        type=cell_name,
        default=SIM_CELL,
        help=help_text or f"cell name: keys live under tandem/<cell>/ (default: {SIM_CELL})",
    )


def existing_file(text: str) -> Path:
    """An argparse type: a file that exists.

    Raises:
        argparse.ArgumentTypeError: no such file.
    """
    path = Path(text)
    if not path.is_file():
        # A FIFO or a device would block the read: only a regular file is accepted.
        msg = f"{path}: not a regular file" if path.exists() else f"{path}: no such file"
        raise argparse.ArgumentTypeError(msg)
    return path


def output_place(path: Path) -> str | None:
    """Why a file cannot be written at `path` (its directory missing, a file, or not writable), else None; a
    directory not there yet but whose nearest existing ancestor is a writable directory can be made."""
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        return f"{path}: cannot write it there ({parent} is not a directory)"
    if not os.access(parent, os.W_OK | os.X_OK):
        return f"{path}: cannot write it there ({parent} is not writable)"
    return None


def output_file(text: str) -> Path:
    """An argparse type: a file to write, in a place it can be written (checked before any work).

    Raises:
        argparse.ArgumentTypeError: a directory, or a place it cannot be written.
    """
    path = Path(text)
    if path.is_dir():
        msg = f"{path}: is a directory; give a file name"
        raise argparse.ArgumentTypeError(msg)
    why = output_place(path)
    if why is not None:
        raise argparse.ArgumentTypeError(why)
    return path


def new_file(text: str) -> Path:
    """An argparse type: a file to write that does not exist yet (never overwritten), in a writable place.

    Raises:
        argparse.ArgumentTypeError: the path exists, or cannot be written.
    """
    path = Path(text)
    if path.exists():
        msg = f"{path}: exists; not overwriting it"
        raise argparse.ArgumentTypeError(msg)
    return output_file(text)


def figure_file(text: str) -> Path:
    """An argparse type: an image to draw, named with a suffix matplotlib writes (`.png` …) or none (PNG).

    Raises:
        argparse.ArgumentTypeError: an unknown suffix, or a directory.
    """
    from matplotlib.backend_bases import FigureCanvasBase  # only when a figure is asked for

    path = Path(text)
    kinds = FigureCanvasBase.get_supported_filetypes()
    suffix = path.suffix.lower().lstrip(".")
    if path.is_dir() or (suffix and suffix not in kinds):
        known = ", ".join(f".{k}" for k in sorted(kinds))
        msg = f"expected an image file name ending in one of {known}, found {text!r}"
        raise argparse.ArgumentTypeError(msg)
    return output_file(text)


def cell_name(text: str) -> str:
    """An argparse type: a cell name (one key chunk of letters, digits, `_` or `-`).

    Raises:
        argparse.ArgumentTypeError: anything else.
    """
    try:
        CellKeys(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from err
    return text


_ENDPOINT = re.compile(r"^[a-z][a-z0-9+-]*/\S+$")


def endpoint(text: str) -> str:
    """An argparse type: a Zenoh endpoint PROTOCOL/ADDRESS, e.g. `tcp/127.0.0.1:7447`.

    Raises:
        argparse.ArgumentTypeError: anything else.
    """
    if not _ENDPOINT.match(text):
        msg = f"expected a Zenoh endpoint PROTOCOL/ADDRESS like tcp/127.0.0.1:7447, found {text!r}"
        raise argparse.ArgumentTypeError(msg)
    return text


def key_value(text: str) -> tuple[str, str]:
    """An argparse type: KEY=VALUE with a non-empty key (split at the first '=').

    Raises:
        argparse.ArgumentTypeError: no '=' or an empty key.
    """
    key, sep, value = text.partition("=")
    if not sep or not key:
        msg = f"expected KEY=VALUE, found {text!r}"
        raise argparse.ArgumentTypeError(msg)
    return key, value


def add_primitive_arguments(parser: argparse.ArgumentParser) -> None:
    """The positional primitive name and `--distance D`."""
    parser.add_argument("primitive", help="primitive name (x+ y+ x- y- theta+ theta-)")
    add_distance_option(parser)


def add_distance_option(parser: argparse.ArgumentParser) -> None:
    """`--distance D`: robot travel [m], > 0."""
    parser.add_argument(
        "--distance",
        type=positive_number,
        default=None,
        metavar="D",
        help="robot travel [m] (default: the primitive's)",
    )


def primitive_distance(scenario: Scenario, name: str, distance: float | None) -> tuple[PrimitiveSpec, float]:
    """The primitive called `name` and the robot travel to use (its default when `distance` is None).

    Raises:
        UsageError: unknown primitive (the valid names listed) or a distance that is not > 0.
    """
    try:
        prim = scenario.primitive(name)
    except KeyError as err:
        raise UsageError(str(err.args[0])) from err
    d = prim.distance_m if distance is None else distance
    if not (d > 0.0 and math.isfinite(d)):
        msg = f"--distance must be > 0 m, got {d}"
        raise UsageError(msg)
    return prim, d


def add_jobs_option(parser: argparse.ArgumentParser | argparse._MutuallyExclusiveGroup) -> None:
    """`--jobs J`: parallel processes, ≥ 1 (None: one per core)."""
    parser.add_argument(
        "--jobs", type=positive_int, default=None, metavar="J", help="parallel processes (default: one per core)"
    )


DASK_PORT = 8786
"""The Dask scheduler's usual port, used when a `--cluster` address gives none."""
_DASK_ADDRESS = re.compile(
    r"^tcp://(?P<host>[A-Za-z0-9](?:[A-Za-z0-9.-]*[A-Za-z0-9])?|\[[0-9A-Fa-f:.]+\])(?::(?P<port>\d+))?$"
)


def cluster_address(text: str) -> str:
    """An argparse type: a Dask scheduler address `tcp://HOST[:PORT]` (port 1–65535, default 8786), with its port.

    Raises:
        argparse.ArgumentTypeError: anything else.
    """
    m = _DASK_ADDRESS.match(text)
    port = int(m["port"]) if m and m["port"] is not None else DASK_PORT
    if m is None or not 1 <= port <= 65535:
        msg = f"expected a Dask scheduler address tcp://HOST:PORT like tcp://10.0.0.5:8786, found {text!r}"
        raise argparse.ArgumentTypeError(msg)
    return f"tcp://{m['host']}:{port}"


def add_work_options(parser: argparse.ArgumentParser) -> None:
    """`--jobs J` (local processes) or `--cluster tcp://HOST:PORT` (a Dask scheduler's workers), not both."""
    where = parser.add_mutually_exclusive_group()
    add_jobs_option(where)
    where.add_argument(
        "--cluster",
        type=cluster_address,
        default=None,
        metavar="ADDRESS",
        help="run the work items on the workers of this Dask scheduler, e.g. tcp://10.0.0.5:8786 (default: locally)",
    )


def add_json_option(parser: argparse.ArgumentParser) -> None:
    """`--json`: one JSON object on the last line of stdout."""
    parser.add_argument("--json", action="store_true", help="print one JSON object on the last line of stdout")


def require_file(path: Path) -> None:
    """Refuse a path that is not an existing file (a `UsageError` naming it)."""
    if not path.is_file():
        msg = f"{path}: no such file"
        raise UsageError(msg)


def scenario_path(args: argparse.Namespace) -> Path:
    """The scenario file of `add_scenario_options`, resolved (`resolve_path`).

    Raises:
        UsageError: none was given and there is no default.
    """
    if not isinstance(args.scenario, str):
        msg = f"a scenario is needed: give it as {_POSITIONAL} or as {_OPTION} FILE"
        raise UsageError(msg)
    return resolve_scenario(args.scenario)


def scenario_from_args(args: argparse.Namespace) -> Scenario:
    """Load the scenario of `add_scenario_options` with its `--set` overrides.

    Raises:
        UsageError: no scenario was given and there is no default.
        ScenarioError: the file or an override has problems (all of them listed).
    """
    return load_scenario(scenario_path(args), args.overrides)


def derived_scenario_out(out: Path, source: Path, what: str) -> None:
    """Check the `--out` of a command that writes a scenario extending `source` (`what`: "synthesised" …).

    `out` may be none of the files the input reads: the input, or any file of its `extends` chain, compared as
    files (device and inode), so neither a hard link, a symbolic link nor another spelling of a path gets past.
    Writing over one would lose it, and leave files that extend each other.

    Raises:
        UsageError: `out` is the input or a file it extends, a directory, or in no existing directory.
    """
    from tandem.config.scenario_file import extends_chain

    if out.is_dir() or not out.parent.resolve().is_dir():
        msg = f"--out {out}: expected a file in an existing directory"
        raise UsageError(msg)
    if out.exists():
        for k, read in enumerate(extends_chain(source)):
            if os.path.samefile(out, read):
                which = "is the input scenario" if k == 0 else f"is {read}, which the input extends"
                msg = f"--out {out}: {which}; write the {what} one beside it"
                raise UsageError(msg)


def write_scenario_out(out: Path, text: str) -> None:
    """Write `--out` through a temporary file beside it and rename: a failed write leaves no half file, and the
    file is replaced, not written through (a hard link to another file keeps that file's content).

    Raises:
        UsageError: it cannot be written.
    """
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(out)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        msg = f"--out {out}: cannot write it ({err.strerror})"
        raise UsageError(msg) from err


def scenario_as_measured(args: argparse.Namespace) -> Scenario:
    """`scenario_from_args`, its E_t, E_θ, E_v widened to what its `[calibration]` measured (each widening
    warned on stderr, naming the bound a lab must widen): what a robustness proof must hold for."""
    from planner.uncertainty import measured_errors  # imported here: most commands never need the planner

    scenario = scenario_from_args(args)
    errors, notes = measured_errors(scenario)
    for note in notes:
        print(f"tandem: warning: {note}", file=sys.stderr)
    return replace(scenario, errors=errors) if notes else scenario


def require_hardware_cell(path: Path, scenario: Scenario, keys: Path | None, insecure: bool) -> None:
    """What `--backend hardware` needs before any planning or process: a `[hardware]` section, and a bus it can
    secure as asked (`tandem.run.hardware.check_bus_plan`, for the processes this machine runs).

    Raises:
        UsageError: no `[hardware]` section; SecurityError (a usage error): a bus that cannot be secured.
    """
    if scenario.hardware is None:
        msg = f"{path}: --backend hardware needs a [hardware] section (cell, ports, listen, tracker)"
        raise UsageError(msg)
    from tandem.run.hardware import check_bus_plan, local_identities

    check_bus_plan(scenario.hardware.listen, keys, insecure, local_identities(scenario.hardware))


def measured_overrides(scenario: Scenario) -> list[str]:
    """The `--set` values that widen `scenario`'s E_t, E_θ, E_v to what its `[calibration]` measured (each
    widening warned on stderr, as `scenario_as_measured`): for commands whose child processes load the scenario
    from its file (`tandem trials --cell runtime`), so they run on the same bounds."""
    from planner.uncertainty import measured_errors

    errors, notes = measured_errors(scenario)
    for note in notes:
        print(f"tandem: warning: {note}", file=sys.stderr)
    e, out = scenario.errors, []
    if errors.E_t_m != e.E_t_m:
        out.append(f"errors.E_t_m={errors.E_t_m!r}")
    if errors.E_theta_rad != e.E_theta_rad:
        out.append(f"errors.E_theta_deg={math.degrees(errors.E_theta_rad)!r}")
    if errors.E_v_m_s != e.E_v_m_s:
        out.append(f"errors.E_v_m_s={errors.E_v_m_s!r}")
    return out


def _finite(value: Any) -> Any:
    """JSON has no inf or NaN: write them as null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def emit_json(obj: dict[str, Any], stream: TextIO | None = None) -> None:
    """Write `obj` as one line of strict JSON (inf and NaN become null)."""
    out = stream or sys.stdout
    out.write(json.dumps(_finite(obj), allow_nan=False, separators=(",", ":")) + "\n")
    out.flush()


@contextmanager
def progress_bar(total: int, desc: str, enabled: bool = True) -> Iterator[Any]:
    """A tqdm bar on stderr that shows only on a terminal; yields a callback progress(done, total)."""
    from tqdm import tqdm

    bar = tqdm(total=total, desc=desc, unit="step", leave=False, disable=None if enabled else True, file=sys.stderr)
    last = [0]

    def update(done: int, steps: int) -> None:
        if steps != bar.total:
            bar.total = steps
        bar.update(done - last[0])
        last[0] = done

    try:
        yield update
    finally:
        bar.close()


def chosen_primitives(scenario: Scenario, asked: Sequence[str] | None, purpose: str) -> list[str]:
    """The primitives a command works on: `asked`, or every one of the scenario's, checked by name.

    Raises:
        UsageError: the scenario has none (`purpose` says what for), or an asked name is not among them.
    """
    if not scenario.primitives:
        msg = f"scenario {scenario.name!r} has no primitives to {purpose}: make them with `tandem synthesize`"
        raise UsageError(msg)
    names = list(asked) if asked else [p.name for p in scenario.primitives]
    valid = {p.name for p in scenario.primitives}
    unknown = [n for n in names if n not in valid]
    if unknown:
        msg = f"unknown primitive(s) {' '.join(unknown)}; valid: {' '.join(p.name for p in scenario.primitives)}"
        raise UsageError(msg)
    return names
