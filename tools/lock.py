"""The lock's two helpers for the Makefile: bootstrap uv at its locked version, check the venv against the lock.

`python tools/lock.py bootstrap` prints uv's requirement line from uv.lock (version and the sha256 of every
wheel), for `pip install --require-hashes`: the installer itself comes from the registry at the version and
bytes the lock names. `python tools/lock.py check-venv` compares `pip freeze --all` of this interpreter's
environment with `uv export` of the lock (markers evaluated for this interpreter) and exits 1 on any package
missing, extra, unpinned or at another version. Standard library only but for `packaging` (in the lock).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
LOCK = REPO / "uv.lock"


def _canonical(name: str) -> str:
    return name.lower().replace("_", "-").replace(".", "-")


def bootstrap_requirement(lock: Path = LOCK) -> str:
    """`uv==X --hash=sha256:… …`: the locked uv, every one of its wheels' hashes."""
    data = tomllib.loads(lock.read_text(encoding="utf-8"))
    entries = [p for p in data["package"] if p["name"] == "uv"]
    if len(entries) != 1:
        msg = f"{lock}: expected one locked version of uv, found {len(entries)}"
        raise SystemExit(msg)
    (uv,) = entries
    hashes = [w["hash"] for w in uv.get("wheels", [])]
    return " ".join([f"uv=={uv['version']}", *(f"--hash={h}" for h in hashes)])


def locked_for_this_interpreter(uv: Path) -> dict[str, str]:
    """Every package the lock installs here (project and dev group), name → version, markers evaluated."""
    from packaging.requirements import Requirement

    out = subprocess.run(
        [str(uv), "export", "--frozen", "--no-hashes", "--no-emit-project", "--no-header", "--no-annotate"],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    pins: dict[str, str] = {}
    for raw in out.splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        req = Requirement(line)
        if req.marker is not None and not req.marker.evaluate():
            continue
        (spec,) = req.specifier
        pins[_canonical(req.name)] = spec.version
    return pins


def frozen(python: Path) -> tuple[dict[str, str], list[str]]:
    """`pip freeze --all` of an interpreter: name → version, and every line that is no `name==version` pin."""
    out = subprocess.run(
        [str(python), "-m", "pip", "freeze", "--all", "--disable-pip-version-check"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    pins: dict[str, str] = {}
    other: list[str] = []
    for line in out.splitlines():
        if line.startswith("#") or not line.strip():
            continue
        if line.startswith("-e "):
            continue  # the project itself, editable: the lock names it by path, not by version
        name, sep, version = line.partition("==")
        if not sep:
            other.append(line)
            continue
        pins[_canonical(name)] = version
    return pins, other


def compare(locked: dict[str, str], installed: dict[str, str], unpinned: list[str]) -> list[str]:
    """Every difference between the lock and the venv, one line each (empty: they are equal)."""
    problems = [f"unpinned: {line}" for line in unpinned]
    problems += [f"missing: {n}=={v} (locked)" for n, v in sorted(locked.items()) if n not in installed]
    problems += [f"extra: {n}=={v} (not in the lock)" for n, v in sorted(installed.items()) if n not in locked]
    problems += [
        f"different: {n}=={installed[n]} installed, {v} locked"
        for n, v in sorted(locked.items())
        if n in installed and installed[n] != v
    ]
    return problems


def build_pins_disagreeing(pyproject: Path = REPO / "pyproject.toml", lock: Path = LOCK) -> list[str]:
    """Each `[tool.uv] build-constraint-dependencies` pin whose package the lock holds at another version."""
    from packaging.requirements import Requirement

    project = tomllib.loads(pyproject.read_text(encoding="utf-8"))
    locked = {_canonical(p["name"]): p.get("version") for p in tomllib.loads(lock.read_text("utf-8"))["package"]}
    problems = []
    for line in project.get("tool", {}).get("uv", {}).get("build-constraint-dependencies", []):
        req = Requirement(line)
        version = locked.get(_canonical(req.name))
        if version is None or version not in req.specifier:
            problems.append(f"build pin {line!r}: the lock holds {req.name} {version or 'not at all'}")
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("bootstrap", help="print uv's locked requirement line with hashes")
    check = sub.add_parser("check-venv", help="compare pip freeze of this interpreter's venv with uv.lock")
    check.add_argument("--json", action="store_true", help="one JSON object on the last line")
    args = parser.parse_args(argv)
    if args.command == "bootstrap":
        print(bootstrap_requirement())
        return 0
    python = Path(sys.executable)
    locked = locked_for_this_interpreter(python.parent / "uv")
    installed, unpinned = frozen(python)
    problems = compare(locked, installed, unpinned) + build_pins_disagreeing()
    if args.json:
        print(json.dumps({"equal": not problems, "packages": len(installed), "problems": problems}))
    elif problems:
        print(f"{python.parent.parent}: the venv differs from uv.lock:", *problems, sep="\n  ", file=sys.stderr)
    else:
        print(f"{python.parent.parent}: {len(installed)} packages, exactly the lock")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
