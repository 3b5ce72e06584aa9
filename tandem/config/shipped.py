"""The scenarios Tandem ships, found by name: `tandem plan assembly` wherever Tandem is installed.

They are package data (`tandem/scenarios/*.toml`, in the wheel too), so a command run from any directory, of
an editable install or of the wheel, finds the same files. A path that exists always wins over a name.
"""

from __future__ import annotations

from pathlib import Path

SHIPPED_DIR = Path(__file__).resolve().parent.parent / "scenarios"
"""Where the shipped scenarios lie (inside the installed `tandem` package)."""


def shipped_names() -> list[str]:
    """The names of the shipped scenarios (file names without `.toml`), sorted."""
    return sorted(p.stem for p in SHIPPED_DIR.glob("*.toml"))


def shipped_scenario(name: str) -> Path | None:
    """The shipped scenario called `name` (`assembly` or `assembly.toml`), or None if there is none."""
    stem = name.removesuffix(".toml")
    if not stem or "/" in stem or "\\" in stem or stem.startswith("."):
        return None
    path = SHIPPED_DIR / f"{stem}.toml"
    return path if path.is_file() else None


def resolve_scenario(text: str | Path) -> Path:
    """A scenario argument as a file: the path when it exists, else the shipped scenario of that name.

    Returns the path as given when neither exists, for the loader to refuse with the file named; `hint()` says
    what names there are.
    """
    path = Path(text)
    if path.exists():
        return path
    shipped = shipped_scenario(str(text))
    return shipped if shipped is not None else path


def hint() -> str:
    """One sentence naming the shipped scenarios, for an error about a file that does not exist."""
    return "shipped scenarios, by name: " + ", ".join(shipped_names())


def is_shipped(path: Path) -> bool:
    """`path` is one of the shipped scenario files."""
    try:
        return path.resolve().parent == SHIPPED_DIR
    except OSError:
        return False
