"""Fixtures of the plant tests: recorded logs of the shipped scenarios, made once per session."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from dbc import load_database
from plant.frames import RigFramer
from plant.parameters import load_parameters
from plant.recorder import record
from plant.rig import Rig
from plant.scenario import load_scenario

Recorder = Callable[..., Path]


@pytest.fixture(scope="session")
def record_log(tmp_path_factory: pytest.TempPathFactory) -> Recorder:
    """Record a scenario to a log (cached per argument set) and return its path."""
    cache: dict[tuple[object, ...], Path] = {}

    def _record(
        scenario: str,
        suffix: str = ".log",
        *,
        duration: float | None = None,
        seed: int = 0,
        mismatch: float = 0.0,
    ) -> Path:
        key = (scenario, suffix, duration, seed, mismatch)
        if key not in cache:
            sc = load_scenario(scenario)
            rig = Rig(sc, load_parameters(), seed=seed, mismatch=mismatch)
            path = tmp_path_factory.mktemp("logs") / f"{scenario}{suffix}"
            record(rig, RigFramer(load_database()), path, duration or sc.duration)
            cache[key] = path
        return cache[key]

    return _record
