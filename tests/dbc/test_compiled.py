"""The note a first run gives while numba compiles, silence once cached, and the warm-up registry."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest

from clutch_gateway.dbc import compiled

TINY = '''
from numba import njit


@njit(cache=True)
def inner(x):
    return x * 2.0


@njit(cache=True)
def outer(x):
    return inner(x) + 1.0
'''

RUN = '''
import logging, sys
sys.path.insert(0, sys.argv[1])
logging.basicConfig(level=logging.INFO, format="%(message)s")
from clutch_gateway.dbc.compiled import compile_notice
import tiny
with compile_notice("the tiny functions", logging.getLogger("t")) as watch:
    assert tiny.outer(1.0) == 3.0
print(watch.compiled)
'''


def _run(tmp_path: Path, cache: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    return subprocess.run(
        [sys.executable, "-c", RUN, str(tmp_path)],
        capture_output=True,
        text=True,
        env=env,
        check=True,
        timeout=300,
    )


def test_a_first_run_says_it_compiles_and_where_it_caches_a_later_run_says_nothing(tmp_path: Path) -> None:
    (tmp_path / "tiny.py").write_text(TINY)
    cache = tmp_path / "numba-cache"
    first = _run(tmp_path, cache)
    note, done = first.stderr.splitlines()
    assert note == f"compiling the tiny functions for this machine (first run; cached in {cache}) ..."
    assert done.startswith("... compiled the tiny functions in ") and done.endswith(" s")
    # One compilation: outer's, inside which numba compiles inner.
    assert first.stdout.strip() == "1"
    assert any(cache.rglob("*.nbi")), "numba wrote no index into NUMBA_CACHE_DIR"
    second = _run(tmp_path, cache)
    assert (second.stderr, second.stdout.strip()) == ("", "0")


def test_warm_up_runs_the_packages_registered_steps_then_the_callers(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(compiled, "_WARM_UPS", {})
    calls: list[str] = []
    compiled.register_warm_up("plant", lambda: calls.append("plant's own"))
    compiled.register_warm_up("gateway", lambda: calls.append("not the plant's"))
    with (
        caplog.at_level(logging.INFO),
        compiled.warm_up(("plant",), "the rig", logging.getLogger("t")) as watch,
    ):
        calls.append("caller")
    assert calls == ["plant's own", "caller"]
    # Nothing compiled: nothing said.
    assert (watch.compiled, watch.seconds, caplog.records) == (0, 0.0, [])
