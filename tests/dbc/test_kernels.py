"""The gateway's kernels compiled ahead of time: numba's bytes, no numba at run time, the notes."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest

from clutch_gateway.dbc import kernels
from clutch_gateway.gateway.config import load_config
from clutch_gateway.gateway.estimators import actuator_model, ukf_kernel
from clutch_gateway.gateway.replay import replay
from clutch_gateway.plant.recorder import record_scenario
from clutch_gateway.plant.scenario import list_scenarios

#: Estimator choices of the comparison: the UKF on both clutches (the default), and each
#: other estimator that runs compiled code (the model's propagation) on one clutch.
ESTIMATORS = ("ukf", "A=model,B=iss", "A=ukf,B=smo")

TINY = '''
from clutch_gateway.dbc.kernels import njit


@njit(cache=True)
def _inner(x):
    return x * 2.0


@njit(cache=True)
def _twice_plus_one(x):
    return _inner(x) + 1.0
'''

RUN = '''
import logging, sys
sys.path.insert(0, sys.argv[1])
logging.basicConfig(level=logging.INFO, format="%(message)s")
from clutch_gateway.dbc import kernels
kernels.EXPORTS = (kernels.Export("tiny_kernels", "_twice_plus_one", "f8(f8)"),)
kernels.SOURCES = ("tiny_kernels",)
import tiny_kernels
loaded = kernels.load_ahead_of_time(logging.getLogger("t"))
print(loaded, kernels.compiled(tiny_kernels._twice_plus_one)(1.0), "numba" in sys.modules)
'''


@pytest.fixture
def built() -> None:
    """The suite's fixture built the module: it cannot without a C compiler, which CI has."""
    if not kernels.module_path().exists():
        why = "the kernels could not be compiled ahead of time here (no C compiler or Python headers?)"
        if os.environ.get("CI") == "true":
            pytest.fail(f"{why}; .ci/run installs them", pytrace=False)
        pytest.skip(why)


@pytest.fixture
def own_kernels(monkeypatch: pytest.MonkeyPatch) -> None:
    """What a test loads ahead of time stays its own: the rest of the suite runs numba's kernels."""
    monkeypatch.setattr(kernels, "_AHEAD", {})


def _tiny(tmp_path: Path, cache: Path, **env: str) -> subprocess.CompletedProcess[str]:
    (tmp_path / "tiny_kernels.py").write_text(TINY)
    environment = {k: v for k, v in os.environ.items() if k != kernels.KERNELS_ENV}
    return subprocess.run([sys.executable, "-c", RUN, str(tmp_path)], capture_output=True, text=True,
                          env={**environment, "NUMBA_CACHE_DIR": str(cache), **env}, check=True,
                          timeout=600)


@pytest.mark.slow
def test_the_kernels_compiled_ahead_of_time_give_numbas_bytes(tmp_path: Path, built: None,
                                                              own_kernels: None) -> None:
    logs = []
    for scenario in list_scenarios():
        log = tmp_path / f"{scenario.name}.log"
        record_scenario(scenario.name, log, duration=2.0, seed=3, mismatch=0.05)
        logs.append(log)
    configs = {e: load_config({"estimator": e}, {}, None) for e in ESTIMATORS}

    def replay_all(tag: str) -> dict[tuple[str, str], tuple[bytes, object]]:
        out = {}
        for log in logs:
            for name, config in configs.items():
                written = tmp_path / f"{log.stem}-{name.replace(',', '_')}-{tag}.log"
                result = replay(log, written, config, series=False)
                out[(log.stem, name)] = (written.read_bytes(), result.counts)
        return out

    jit = replay_all("jit")
    assert kernels.load_ahead_of_time(logging.getLogger("test"))
    # The replays below run on the module's functions, not numba's dispatchers.
    assert kernels.compiled(ukf_kernel.ukf_step) is not ukf_kernel.ukf_step
    assert kernels.compiled(actuator_model._propagate) is not actuator_model._propagate
    ahead = replay_all("ahead")
    assert len(ahead) == len(logs) * len(ESTIMATORS) >= 12
    for key, (written, counts) in jit.items():
        assert ahead[key][0] == written, f"{key}: the logs differ"
        assert ahead[key][1] == counts, f"{key}: the counts differ"


def test_a_replay_on_them_never_imports_numba(tmp_path: Path, built: None) -> None:
    log = tmp_path / "step.log"
    record_scenario("step", log, duration=0.2)
    code = ("import sys; from clutch_gateway.gateway.cli import main; "
            "rc = main(['replay', sys.argv[1]]); print(rc, 'numba' in sys.modules)")
    env = {k: v for k, v in os.environ.items() if k != kernels.KERNELS_ENV}
    done = subprocess.run([sys.executable, "-c", code, str(log)], capture_output=True, text=True, env=env,
                          check=True, timeout=300)
    assert done.stdout.splitlines()[-1] == "0 False"
    # Built by the suite's fixture: nothing compiled, nothing said.
    assert "compil" not in done.stderr
    # The same with numba's kernels: numba is what runs them.
    jit = subprocess.run([sys.executable, "-c", code, str(log)], capture_output=True, text=True,
                         env={**env, kernels.KERNELS_ENV: "jit"}, check=True, timeout=300)
    assert jit.stdout.splitlines()[-1] == "0 True"


def test_a_first_run_builds_them_and_says_so_and_a_later_one_loads_them_without_numba(
    tmp_path: Path, built: None
) -> None:
    cache = tmp_path / "cache"
    first = _tiny(tmp_path, cache)
    note, done = first.stderr.splitlines()
    where = cache / "clutch_gateway"
    assert note == (f"compiling the gateway's kernels ahead of time for this machine (first run; cached in "
                    f"{where}) ...")
    assert done.startswith("... compiled the gateway's kernels in ") and done.endswith(" s")
    assert first.stdout.split() == ["True", "3.0", "True"]
    assert [p.name.startswith(kernels.MODULE_PREFIX) for p in where.iterdir()] == [True]
    later = _tiny(tmp_path, cache)
    assert (later.stderr, later.stdout.split()) == ("", ["True", "3.0", "False"])
    chosen = _tiny(tmp_path, cache, **{kernels.KERNELS_ENV: "jit"})
    assert (chosen.stderr, chosen.stdout.split()) == ("", ["False", "3.0", "True"])


def test_without_a_compiler_it_says_why_in_one_line_and_numba_compiles_them(tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    done = _tiny(tmp_path, cache, CC=str(tmp_path / "no-such-compiler"))
    note, why = done.stderr.splitlines()
    assert note.startswith("compiling the gateway's kernels ahead of time")
    assert why.startswith("cannot compile the gateway's kernels ahead of time (")
    assert why.endswith("); numba compiles them at run time")
    assert done.stdout.split() == ["False", "3.0", "True"]
    # Nothing half-built is left to be loaded by the next run.
    assert list((cache / "clutch_gateway").iterdir()) == []


def test_a_changed_source_is_another_module(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "tiny_kernels.py").write_text(TINY)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(kernels, "SOURCES", ("tiny_kernels",))
    before = kernels.module_name()
    assert before.startswith(kernels.MODULE_PREFIX) and kernels.module_name() == before
    (tmp_path / "tiny_kernels.py").write_text(TINY.replace("x * 2.0", "x * 3.0"))
    assert kernels.module_name() != before
