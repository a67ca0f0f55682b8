"""The oracle: the compiled UKF backend against the filterpy backend, tick by tick.

Each log is recorded from the rig as ``clutch-plant record`` writes it (every shipped
scenario, and runs with the PS4 faults of docs/faults.md) and replayed through the
gateway's core with both clutches on a twin estimator: one ``ukf`` of each backend, fed
the very inputs and interval the core hands the twin. Every tick, both must take the same
decisions (status, source, gated, forced, mode, the release watch's floor, and the counts
of repairs, rejections, alarms, re-initialisations and kiss points) and give estimates
within 1e-6 MPa (pressure and std). The faulted runs (clutch A's PS4; clutch B on the
open-loop model there) are chosen to exercise every decision, and the test checks that they
did, so that it cannot pass on runs in which nothing happens.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np
import pytest

from clutch_gateway.dbc import load_database
from clutch_gateway.gateway.config import GatewayConfig, load_config
from clutch_gateway.gateway.core import GatewayCore, estimator_context
from clutch_gateway.gateway.errors import ConfigError
from clutch_gateway.gateway.estimators.base import (
    ClutchInputs,
    Estimator,
    EstimatorContext,
    Source,
    StepOutput,
)
from clutch_gateway.gateway.estimators.model import ModelEstimator
from clutch_gateway.gateway.estimators.supervisor import Mode
from clutch_gateway.gateway.estimators.ukf import UkfEstimator
from clutch_gateway.gateway.replay import replay
from clutch_gateway.plant.recorder import record_scenario

#: Largest difference of pressure and std allowed between the backends, Pa (1e-6 MPa).
TOLERANCE = 1.0
#: Largest difference of the kiss watch's hold (a factor on the kiss stroke) allowed: it
#: follows sqrt(P_xx), whose rounding the output node's 0.01 Pa solve passes on (1e-8 seen).
HOLD_TOLERANCE = 1e-6
_COUNTS = ("covariance_repairs", "nis_rejections", "nis_alarms", "reinits", "kiss_points")


@dataclass
class Tally:
    """What a twin saw: ticks compared, the decisions taken, the first disagreement."""

    ticks: int = 0
    decisions: Counter[str] = field(default_factory=Counter)
    mismatches: list[str] = field(default_factory=list)
    largest: float = 0.0


class Twin(Estimator):
    """Both backends of the UKF on one clutch, stepped on the same inputs, compared every tick."""

    source = Source.UKF
    requires = UkfEstimator.requires

    def __init__(self, clutch: str, rate_hz: float, context: EstimatorContext, tally: Tally) -> None:
        super().__init__(clutch, rate_hz, context)

        def backend(name: str) -> UkfEstimator:
            options = MappingProxyType({**context.options, "backend": name})
            return UkfEstimator(clutch, rate_hz, EstimatorContext(context.pressure_max, context.nis_window,
                                                                  context.nis_confidence, options))

        self.compiled, self.reference = backend("compiled"), backend("filterpy")
        self.tally = tally

    def _decisions(self, est: UkfEstimator, out: StepOutput) -> tuple[object, ...]:
        counts = tuple(getattr(est.stats, name) for name in _COUNTS)
        return (out.status, out.source, est.gated, est.forced, est.mode, est.kiss_watch.hold,
                est.release_held, *counts)

    def _step(self, inputs: ClutchInputs, dt: float) -> StepOutput:
        a = self.compiled._step(inputs, dt)
        b = self.reference._step(inputs, dt)
        t = self.tally
        t.ticks += 1
        da, db = self._decisions(self.compiled, a), self._decisions(self.reference, b)
        # The hold is compared as a number below; here only whether it is on.
        da, db = (*da[:5], da[5] > 0.0, *da[6:]), (*db[:5], db[5] > 0.0, *db[6:])
        if da != db and len(t.mismatches) < 5:
            t.mismatches.append(f"clutch {self.clutch} tick {t.ticks}: compiled {da} != filterpy {db}")
        for x, y in ((a.pressure, b.pressure), (a.std, b.std)):
            both_nan = math.isnan(x) and math.isnan(y)
            diff = 0.0 if both_nan else abs(x - y)
            if not diff <= TOLERANCE and len(t.mismatches) < 5:
                t.mismatches.append(f"clutch {self.clutch} tick {t.ticks}: estimate {a} != {b}")
            if not both_nan:
                t.largest = max(t.largest, diff)
        hold = abs(self.compiled.kiss_watch.hold - self.reference.kiss_watch.hold)
        if hold > HOLD_TOLERANCE and len(t.mismatches) < 5:
            t.mismatches.append(f"clutch {self.clutch} tick {t.ticks}: hold differs by {hold}")
        # The flags stand still while the model runs: counted on the filter's ticks only.
        filtering = a.source is not Source.MODEL
        t.decisions["gated"] += int(self.compiled.gated and filtering)
        t.decisions["forced"] += int(self.compiled.forced and filtering)
        t.decisions["frozen or fallback"] += int(self.compiled.mode is Mode.FALLBACK)
        t.decisions["recovering"] += int(self.compiled.mode is Mode.RECOVERING)
        t.decisions["settling"] += int(self.compiled.mode is Mode.SETTLING)
        t.decisions["source model"] += int(a.source is Source.MODEL)
        t.decisions["release held"] += int(self.compiled.release_held)
        return a

    def counts(self) -> dict[str, int]:
        """The compiled backend's counters (equal to the reference's: checked every tick)."""
        return {name: getattr(self.compiled.stats, name) for name in _COUNTS}


def _twin_run(tmp_path: Path, scenario: str, *, duration: float | None = None, mismatch: float = 0.05,
              seed: int = 0, faults: tuple[str, ...] = (), options: dict[str, float] | None = None,
              clutches: tuple[str, ...] = ("A", "B")) -> tuple[Tally, dict[str, int]]:
    """Record ``scenario`` with ``faults``, replay it with a twin on ``clutches`` (the open-loop
    model on the other, which keeps the replay quick); the tally and the counts."""
    log = tmp_path / f"{scenario}.log"
    record_scenario(scenario, log, duration=duration, seed=seed, mismatch=mismatch, faults=faults)
    db = load_database()
    cfg = GatewayConfig(options=MappingProxyType({"ukf": MappingProxyType(options or {})}))
    tally = Tally()
    twins = {c: Twin(c, 1000.0, estimator_context(cfg, "ukf"), tally) for c in clutches}
    others = {c: ModelEstimator(c, 1000.0, estimator_context(cfg, "model")) for c in ("A", "B")
              if c not in clutches}
    core = GatewayCore(db, cfg, estimator_instances={**twins, **others})
    replay(log, None, cfg, db=db, core=core)
    assert not core.faults, core.faults
    counts: Counter[str] = Counter()
    for twin in twins.values():
        counts.update(twin.counts())
    return tally, dict(counts)


def _assert_agree(tally: Tally) -> None:
    assert tally.ticks > 0
    assert not tally.mismatches, "\n".join(tally.mismatches)
    assert tally.largest <= TOLERANCE


#: Every shipped scenario with the clutches it moves (a clutch held vented would only repeat
#: its first ticks).
_SHIPPED = {"step": ("A",), "step-b": ("B",), "sine": ("A",), "shift-1-2": ("A", "B"), "warm-up": ("A", "B")}
#: Seconds compared where not the whole scenario: the warm-up's first three engagements of
#: each clutch (30-42 degC), the rest repeats them at other temperatures.
_DURATION = {"warm-up": 12.0}


def test_every_shipped_scenario_is_compared() -> None:
    from clutch_gateway.plant.scenario import list_scenarios

    assert {sc.name for sc in list_scenarios()} == set(_SHIPPED)


@pytest.mark.parametrize("scenario", list(_SHIPPED))
def test_the_backends_agree_on_every_shipped_scenario(tmp_path: Path, scenario: str) -> None:
    clutches, duration = _SHIPPED[scenario], _DURATION.get(scenario)
    tally, counts = _twin_run(tmp_path, scenario, clutches=clutches, duration=duration)
    _assert_agree(tally)
    if scenario == "shift-1-2":
        # Clutch A's release after the upshift: the model's piston reaches its stop first.
        assert tally.decisions["release held"] > 0, tally.decisions
    print(f"{scenario}: {tally.ticks} ticks, largest difference {tally.largest:.2e} Pa, {counts}")


#: Faulted runs, each chosen for the decisions it forces (docs/faults.md; test_sensor_faults.py).
_FAULTED = {
    # A stuck PS4 through the release: frozen, fallback on the model, recovery.
    "stuck": ("step", 2.6, ("stuck:ps4_a@1.9+0.3",), {}),
    # Held far off: the gate skips, then forces samples in; the NIS alarm.
    "held far off": ("step", 2.0, ("stuck:ps4_a=0.6MPa@1.5+0.3",), {}),
    # Spikes 4 ms apart: each gated, together an alarm.
    "spikes": ("step", 1.9, tuple(f"spike:ps4_a=0.3MPa@{1.5 + 0.004 * k:.3f}" for k in range(15)), {}),
    # A drift the filter explains as line pressure until it cannot.
    "drift": ("step", 2.4, ("drift:ps4_a=1MPa/s@1.3+0.5",), {}),
    # Frames of PS4 lost: stale inputs, coasting without a sample.
    "dropped frames": ("step", 1.6, ("drop:RIG_PressuresA@1.2+0.03",), {}),
    # Regulated fills whose kisses are seen, one offset taken for a kiss.
    "kisses": ("sine", 2.0, ("offset:ps4_a=0.03MPa@0.72+0.5",), {}),
    # PS4 lost for 1.2 s: the step after it integrates the longest interval, 1 s, and a
    # loosely tuned filter's trace(P) passes the bound (test_ukf.py): re-initialised.
    "reinit": ("step", 2.0, ("drop:RIG_PressuresA@0.5+1.2",), {"divergence_trace": 2.0,
                                                                 "process_noise_pilot": 2.0}),
    # A covariance floor at its largest: the update's smallest eigenvalues fall below it, and
    # the base's eigenvalue repair runs (counted); the same fill through it on both.
    "repairs": ("step", 1.3, (), {"covariance_floor": 1.0e-4}),
}


@pytest.fixture(scope="module")
def faulted(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Tally, dict[str, int]]]:
    out = {}
    for name, (scenario, duration, faults, options) in _FAULTED.items():
        # The faults are on clutch A's PS4; clutch B would only repeat the clean logs.
        out[name] = _twin_run(tmp_path_factory.mktemp("faulted"), scenario, duration=duration, faults=faults,
                              options=options, clutches=("A",))
    return out


@pytest.mark.parametrize("name", list(_FAULTED))
def test_the_backends_agree_under_ps4_faults(faulted: dict[str, tuple[Tally, dict[str, int]]],
                                             name: str) -> None:
    tally, counts = faulted[name]
    _assert_agree(tally)
    print(f"{name}: {tally.ticks} ticks, largest difference {tally.largest:.2e} Pa, {counts}, "
          f"{dict(tally.decisions)}")


def test_the_faulted_runs_exercise_every_decision(faulted: dict[str, tuple[Tally, dict[str, int]]]) -> None:
    decisions: Counter[str] = Counter()
    counts: Counter[str] = Counter()
    for tally, c in faulted.values():
        decisions.update(tally.decisions)
        counts.update(c)
    for name in ("gated", "forced", "frozen or fallback", "recovering", "settling", "source model"):
        assert decisions[name] > 0, name
    for name in _COUNTS:
        assert counts[name] > 0, name


def test_the_backend_is_an_option_checked_at_start_up() -> None:
    ctx = EstimatorContext(options=MappingProxyType({"backend": "filterpy"}))
    assert UkfEstimator("A", 1000.0, ctx).backend == "filterpy"
    assert UkfEstimator("A", 1000.0, EstimatorContext()).backend == "compiled"
    with pytest.raises(ConfigError, match=r"options\.ukf\.backend: 'numba' is not one of compiled, filterpy"):
        UkfEstimator("A", 1000.0, EstimatorContext(options=MappingProxyType({"backend": "numba"})))
    with pytest.raises(ConfigError, match=r"unknown option 'backnd' \(known: backend, alpha"):
        UkfEstimator("A", 1000.0, EstimatorContext(options=MappingProxyType({"backnd": "compiled"})))


@pytest.mark.parametrize(("table", "message"), [
    ('backend = "numba"', r"options\.ukf\.backend: 'numba' is not one of compiled, filterpy"),
    ('backend = 1', r"options\.ukf\.backend: expected a str, got 1"),
    ('backnd = "filterpy"', r"options\.ukf: unknown option 'backnd'"),
])
def test_a_wrong_backend_in_the_config_file_is_a_start_up_error_naming_key_and_file(
        tmp_path: Path, table: str, message: str) -> None:
    path = tmp_path / "gateway.toml"
    path.write_text(f'estimator = "A=ukf,B=model"\n[options.ukf]\n{table}\n', encoding="utf-8")
    with pytest.raises(ConfigError, match=rf"{message}.*gateway\.toml"):
        load_config({}, {}, path)
    path.write_text('[options.ukf]\nbackend = "filterpy"\n', encoding="utf-8")
    assert load_config({}, {}, path).options["ukf"]["backend"] == "filterpy"


def test_the_compiled_backend_imports_neither_filterpy_nor_scipy_stats() -> None:
    import subprocess
    import sys

    code = ("import sys\nfrom clutch_gateway.gateway.estimators.ukf import UkfEstimator\n"
            "from clutch_gateway.gateway.estimators.base import EstimatorContext\n"
            "UkfEstimator('A', 1000.0, EstimatorContext())\n"
            "print(sorted(m for m in sys.modules if m.startswith(('filterpy', 'scipy.stats'))))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_the_compiled_state_is_readable_and_writable_as_filterpys() -> None:
    est = UkfEstimator("A", 1000.0, EstimatorContext())
    ref = UkfEstimator("A", 1000.0, EstimatorContext(options=MappingProxyType({"backend": "filterpy"})))
    np.testing.assert_array_equal(est.filter.x, ref.filter.x)
    np.testing.assert_array_equal(est.filter.P, ref.filter.P)
    assert est.monitor.window == ref.monitor.window
    assert est.monitor.bound == ref.monitor.bound
    assert est.monitor.clip == ref.monitor.clip
    state = est.kernel_state
    assert state is not None and ref.kernel_state is None
    est.filter.P = np.eye(7)
    np.testing.assert_array_equal(state.P, np.eye(7))
