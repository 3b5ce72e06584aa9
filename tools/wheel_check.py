"""The wheel stands outside the repository: build it, install it into a fresh venv, run Tandem from elsewhere.

    python tools/wheel_check.py [--quick] [--keep DIR] [--json]

1. `python -m build --wheel --no-isolation` with this venv's locked setuptools (the pinned backend);
2. the wheel's contents: every package the docs name, the shipped scenarios, `py.typed`, the console script,
   and nothing of the repository's own (tests, bench, tools);
3. a fresh venv (the interpreter running this script) with the wheel installed by uv, the lock's packages as
   constraints (`uv export --no-dev`: the versions `make test` ran with, checked by hash);
4. from a directory outside the repository, with the venv's site-packages mounted read-only when this
   machine allows a private mount namespace (`unshare -m`, as root), so numba has to cache elsewhere:
   `tandem --version`, `tandem scenario`, `tandem scenario assembly` and, unless `--quick`,
   `tandem verify x+ --samples 16`, `tandem plan assembly` and `tandem run assembly --speed 20`.

Exits 1 if any step fails; `--json` prints one object with every step's figures on the last line.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
TOP_LEVEL = (
    "crosscheck",
    "drivers",
    "estimator",
    "executor",
    "geometry",
    "logs",
    "messages",
    "planner",
    "sim_backend",
    "tandem",
)
NOT_SHIPPED = ("tests/", "bench/", "tools/", "docs/")


def _run(cmd: list[str], cwd: Path, timeout: float = 600.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, check=False)


def build_wheel(out: Path) -> Path:
    """The wheel, built from this checkout with this venv's (locked) build backend."""
    proc = _run([sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(out), str(REPO)], REPO)
    shutil.rmtree(REPO / "build", ignore_errors=True)  # setuptools' staging directory
    if proc.returncode != 0:
        raise SystemExit(f"python -m build failed:\n{proc.stdout}\n{proc.stderr}")
    (wheel,) = out.glob("*.whl")
    return wheel


def wheel_contents(wheel: Path) -> dict[str, object]:
    """What the wheel holds, and every way it differs from what the docs promise."""
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        info = next(n for n in names if n.endswith(".dist-info/entry_points.txt"))
        entry_points = z.read(info).decode()
        top = next(n for n in names if n.endswith(".dist-info/top_level.txt"))
        top_level = sorted(z.read(top).decode().split())
    scenarios = sorted(Path(n).stem for n in names if n.startswith("tandem/scenarios/") and n.endswith(".toml"))
    problems = []
    if tuple(top_level) != TOP_LEVEL:
        problems.append(f"top-level import names {top_level}, expected {list(TOP_LEVEL)}")
    problems += [f"{p}py.typed missing" for p in (f"{t}/" for t in TOP_LEVEL) if f"{p}py.typed" not in names]
    if len(scenarios) < 5 or "assembly" not in scenarios:
        problems.append(f"shipped scenarios {scenarios}")
    if "tandem = tandem.cli.main:main" not in entry_points:
        problems.append("no `tandem` console script")
    problems += [f"ships {n}" for n in names if n.startswith(NOT_SHIPPED)]
    return {"files": len(names), "top_level": top_level, "scenarios": scenarios, "problems": problems}


def install(wheel: Path, venv: Path) -> float:
    """A fresh venv with the wheel and the lock's versions of its dependencies; seconds it took."""
    uv = Path(sys.executable).parent / "uv"
    started = time.perf_counter()
    constraints = venv.parent / "constraints.txt"
    export = [str(uv), "export", "--frozen", "--no-dev", "--no-emit-project", "--no-header", "--format"]
    constraints.write_text(_run([*export, "requirements-txt"], REPO).stdout)
    python = str(venv / "bin" / "python")
    for cmd in (
        [str(uv), "venv", "--quiet", "--python", sys.executable, str(venv)],
        [str(uv), "pip", "install", "--quiet", "--python", python, str(wheel), "--constraint", str(constraints)],
    ):
        proc = _run(cmd, venv.parent)
        if proc.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stdout}\n{proc.stderr}")
    return time.perf_counter() - started


def read_only_prefix(site_packages: Path) -> list[str]:
    """`unshare -m sh -c 'mount --bind -o ro SP SP && exec "$@"'`, when this machine allows it; else []."""
    probe = ["unshare", "-m", "sh", "-c", f"mount --bind -o ro {site_packages} {site_packages}"]
    if shutil.which("unshare") is None or _run(probe, Path("/")).returncode != 0:
        return []
    script = f'mount --bind -o ro "{site_packages}" "{site_packages}" && exec "$@"'
    return ["unshare", "-m", "sh", "-c", script, "sh"]


def commands(quick: bool) -> list[list[str]]:
    """The commands a new user would run first, outside the repository."""
    first = [["--version"], ["scenario", "--json"], ["scenario", "assembly", "--json"]]
    if quick:
        return first
    return [
        *first,
        ["verify", "x+", "--samples", "16", "--json"],
        ["plan", "assembly", "--json"],
        ["run", "assembly", "--speed", "20", "--json"],
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="only the commands that compile no kernels")
    parser.add_argument("--keep", type=Path, default=None, help="build and install under DIR, and keep it")
    parser.add_argument("--json", action="store_true", help="one JSON object on the last line of stdout")
    args = parser.parse_args(argv)
    work = args.keep or Path(tempfile.mkdtemp(prefix="tandem-wheel-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        wheel = build_wheel(work / "dist")
        contents = wheel_contents(wheel)
        print(f"built {wheel.name}: {contents['files']} files, import names {', '.join(TOP_LEVEL)}", flush=True)
        venv = work / "venv"
        install_s = install(wheel, venv)
        print(f"installed into a fresh venv in {install_s:.1f} s", flush=True)
        site = Path(
            _run(
                [str(venv / "bin" / "python"), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], work
            ).stdout.strip()
        )
        prefix = read_only_prefix(site)
        outside = work / "elsewhere"
        outside.mkdir(exist_ok=True)
        where = _run([str(venv / "bin" / "python"), "-c", "import tandem; print(tandem.__file__)"], outside).stdout
        steps = []
        ok = not contents["problems"] and where.startswith(str(site))
        for words in commands(args.quick):
            started = time.perf_counter()
            proc = _run([*prefix, str(venv / "bin" / "tandem"), *words], outside, timeout=900.0)
            seconds = time.perf_counter() - started
            last = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else ""
            steps.append({"command": " ".join(["tandem", *words]), "exit": proc.returncode, "s": round(seconds, 1)})
            print(f"  tandem {' '.join(words)}: exit {proc.returncode} in {seconds:.1f} s  {last[:100]}", flush=True)
            if proc.returncode != 0:
                ok = False
                print(proc.stderr[-2000:], file=sys.stderr)
        result = {
            "ok": ok,
            "wheel": wheel.name,
            "contents": contents,
            "imported_from": where.strip(),
            "install_s": round(install_s, 1),
            "site_packages_read_only": bool(prefix),
            "steps": steps,
        }
        if args.json:
            print(json.dumps(result))
        return 0 if ok else 1
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
