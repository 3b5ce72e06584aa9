"""Shared fixtures: the shipped scenario and helpers that build contact problems from Table I."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from geometry.part import PartGeometry
from messages.scenario import Scenario
from tandem.config.scenario_file import load_scenario
from tandem.config.shipped import SHIPPED_DIR
from tandem.task.model import TaskModel, prepare_task

REPO = Path(__file__).resolve().parents[1]
SCENARIO = SHIPPED_DIR / "l_shape.toml"
TINY = REPO / "tests" / "data" / "tiny_task.toml"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Keep every test of the one recorded run (the `recorded` session fixture, about a minute) on one xdist worker.

    Under xdist a session fixture is made once in each worker that needs it; with `--dist loadgroup` this group
    makes it once per run.
    """
    if not config.pluginmanager.hasplugin("xdist"):
        return
    for item in items:
        if "recorded" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.xdist_group("recorded"))


@pytest.fixture(scope="session")
def scenario() -> Scenario:
    """The shipped L-shape scenario."""
    return load_scenario(SCENARIO)


@pytest.fixture(scope="session")
def tiny_task() -> tuple[Scenario, TaskModel]:
    """The tiny task (the assembly's last push) and its model (path, rotation envelopes), planned once per test
    process: 4-6 s each time, and the same for every test that runs the task unchanged (a `[hardware]` section
    or the robots' names change no plan)."""
    scenario = load_scenario(TINY)
    return scenario, prepare_task(scenario, 0)


@pytest.fixture(scope="session")
def part(scenario: Scenario) -> PartGeometry:
    """Body-frame geometry of the shipped part."""
    return PartGeometry.from_spec(scenario.part)


@pytest.fixture(autouse=True)
def _no_global_numpy_rng_use() -> Iterator[None]:
    """Guard: code under test must use injected generators, never numpy's global RNG state."""
    # The legacy global state is exactly what this guard watches, hence the legacy calls: a test that drew
    # from it leaves the seeded stream advanced.
    np.random.seed(1234)  # noqa: NPY002
    yield
    drawn = np.random.randint(0, 2**31)  # noqa: NPY002
    np.random.seed(1234)  # noqa: NPY002
    assert drawn == np.random.randint(0, 2**31), "global numpy RNG was used"  # noqa: NPY002
