"""The settings a Tandem process takes for the whole process, decided here in the shell, never by the core.

`configure_process()` runs first thing in every `tandem` command (and so in every child a run starts with
`python -m tandem.cli`), before the compiled mechanics are imported:

- **numba's cache directory.** The kernels are compiled once and cached next to their sources (`make setup`
  does it). An installed wheel may sit in a read-only site-packages; numba then falls back to the user's cache
  (`~/.cache/numba`), and when that is not writable either it refuses to load the kernels at all ("no locator
  available"). Then the cache goes to a directory of this user's under the system's temporary directory, and
  one log line says so. A `NUMBA_CACHE_DIR` the user set is left alone.
- **glibc malloc's thresholds** (`allocator`), so the solver's freed output arrays stay in the process.

`one_thread_per_process()` is for worker processes that share the cores with as many others;
`parent_death_signal(sig)` makes a process receive `sig` when the one that started it dies (Linux).
"""

from __future__ import annotations

import ctypes
import os
import sys
import tempfile
from collections.abc import MutableMapping
from pathlib import Path

from tandem.compute.allocator import keep_freed_outputs

CACHE_ENV = "NUMBA_CACHE_DIR"
_PR_SET_PDEATHSIG = 1


def parent_death_signal(sig: int) -> bool:
    """Ask Linux to send this process `sig` when the thread that started it ends (`prctl(PR_SET_PDEATHSIG)`).

    Returns:
        Whether the request was taken (False off Linux, or when prctl fails: the caller watches instead).
    """
    if not sys.platform.startswith("linux"):
        return False
    libc = ctypes.CDLL(None, use_errno=True)
    return bool(libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0)


# A module of each package with cached kernels: numba caches beside the source of every @njit(cache=True).
_KERNEL_PACKAGES = ("sim_backend.mechanics", "planner")


def _writable(directory: Path) -> bool:
    """`directory` exists or can be made, and a file can be created in it (what numba's locators try)."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=directory):
            return True
    except OSError:
        return False


def _kernel_dirs() -> list[Path]:
    import importlib.util

    dirs: list[Path] = []
    for name in _KERNEL_PACKAGES:
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.submodule_search_locations:
            dirs.extend(Path(p) / "__pycache__" for p in spec.submodule_search_locations)
    return dirs


def _user_cache() -> Path:
    # numba's user-wide locator: appdirs' user_cache_dir("numba") is $XDG_CACHE_HOME/numba or ~/.cache/numba.
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "numba"


def numba_cache_dir(
    environ: MutableMapping[str, str] | None = None,
    kernel_dirs: list[Path] | None = None,
    user_cache: Path | None = None,
) -> str | None:
    """Set `NUMBA_CACHE_DIR` when numba would find no writable cache; the directory set, or None.

    Args:
        environ: the environment to read and change (default: this process's).
        kernel_dirs: the `__pycache__` directories beside the kernels (default: found from the packages).
        user_cache: numba's user-wide cache (default: `$XDG_CACHE_HOME/numba` or `~/.cache/numba`).
    """
    env = os.environ if environ is None else environ
    if env.get(CACHE_ENV):
        return None
    dirs = _kernel_dirs() if kernel_dirs is None else kernel_dirs
    if dirs and all(_writable(d) for d in dirs):
        return None
    if _writable(user_cache or _user_cache()):
        return None
    fallback = Path(tempfile.gettempdir()) / f"tandem-numba-{os.getuid() if hasattr(os, 'getuid') else 'user'}"
    env[CACHE_ENV] = str(fallback)
    return str(fallback)


def configure_process() -> list[str]:
    """Every process-wide setting of a Tandem process (idempotent; call before importing the kernels).

    Returns what the caller should log once its logging is set up (this runs before it is): one line per
    setting that departs from the defaults a user would expect.
    """
    notes = []
    cache = numba_cache_dir()
    if cache is not None:
        notes.append(
            f"the compiled kernels' directory and the user cache are read-only: numba caches in {cache} "
            f"(set {CACHE_ENV} to choose; the first command after a reboot compiles again)"
        )
    keep_freed_outputs()
    return notes


def one_thread_per_process() -> None:
    """This process's compiled batches run on the calling thread only (numba's thread count set to 1).

    For processes that share the cores with as many others (the workers of `work_pool`): there numba's threads
    only contend with the other processes (measured: `verify` of all six primitives at 1000 samples 7.4–8.4 s
    with one thread per worker process, 8.5–10.0 s with two).
    """
    import numba

    numba.set_num_threads(1)
