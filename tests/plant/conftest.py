"""Fixtures of the plant tests: recorded logs of the shipped scenarios, made once per session."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from clutch_gateway.plant.recorder import record_scenario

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
            path = tmp_path_factory.mktemp("logs") / f"{scenario}{suffix}"
            record_scenario(scenario, path, duration=duration, seed=seed, mismatch=mismatch)
            cache[key] = path
        return cache[key]

    return _record
