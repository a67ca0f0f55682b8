"""Tests of the speed-based clutch-B observers: ISS (Gao et al., IEEE TCST 2010), valve, SMO.

The shift log is recorded once per module from the rig (``shift-1-2``, default sensor
noise, ``--mismatch 0.05``, seed 0: the issue's acceptance log) and replayed through
``benchmarks/bench_observers.py``'s loop, which decodes it with the DBC as the gateway does.

The estimator modules (numba, filterpy, scipy) are imported by the fixture ``obs``, not
at collection.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path
from types import ModuleType, SimpleNamespace

import numpy as np
import pytest

from clutch_gateway.gateway.errors import ConfigError
from clutch_gateway.gateway.estimators.base import (
    ClutchInputs,
    EstimatorContext,
    InputState,
    Measurement,
    Status,
)
from clutch_gateway.gateway.estimators.driveline_model import (
    SPEED_PHASES,
    DrivelineModel,
    Phase,
    default_parameters,
)
from clutch_gateway.gateway.estimators.iss_design import PHASE_KEYS, check_stability, design
from clutch_gateway.gateway.estimators.registry import BUILTIN
from clutch_gateway.gateway.estimators.shift_phase import PhaseThresholds, ShiftPhaseDetector
from clutch_gateway.plant.effects import IDEAL

ROOT = Path(__file__).resolve().parents[2]


def _bench() -> ModuleType:
    path = ROOT / "benchmarks" / "bench_observers.py"
    spec = importlib.util.spec_from_file_location("bench_observers", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def obs() -> SimpleNamespace:
    """The observer classes."""
    from clutch_gateway.gateway.estimators.iss import IssEstimator
    from clutch_gateway.gateway.estimators.smo import SmoEstimator
    from clutch_gateway.gateway.estimators.valve import ValveEstimator
    return SimpleNamespace(Iss=IssEstimator, Smo=SmoEstimator, Valve=ValveEstimator)


@pytest.fixture(scope="module")
def bench(obs: SimpleNamespace) -> ModuleType:
    return _bench()


@pytest.fixture(scope="module")
def shift_traces(bench: ModuleType, tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    # The acceptance log of the observer's design, on the ideal rig. On the default rig its
    # inertia-phase peak is no better than the valve model's (docs/rig-realism.md, and the
    # accuracy table of benchmarks/accuracy_table.py).
    log = bench.record_log(tmp_path_factory.mktemp("iss") / "shift.log", 0.05, 0, effects=IDEAL)
    runs = {k: bench.RUNS[k] for k in ("iss", "iss_paper", "valve", "smo", "smo_small")}
    traces: dict[str, object] = bench.replay_log(log, runs)
    return traces


def _inputs(current: float, w_e: float, w_t: float, w_c: float) -> ClutchInputs:
    def m(v: float) -> Measurement:
        return Measurement(v, InputState.OK, 0.0)
    return ClutchInputs("B", m(current), m(0.0), m(w_e), m(w_t), m(w_c))


# --- design and stability guard -------------------------------------------------------------

def test_shipped_gains_are_the_design() -> None:
    settings = default_parameters("observers")
    for phase, d in design(settings=settings).items():
        shipped = settings.scalar(f"{PHASE_KEYS[phase]}_gain")
        assert shipped == pytest.approx(d.gain, rel=1e-4, abs=1e-6)
        assert d.margin > 0.0
        assert min(d.poles) >= settings.scalar("discrete_pole_min") - 1e-9
        # (11) at every vertex: 1/tau + l g_j >= alpha + gamma/2.
        tau = DrivelineModel.from_parameters().valve_time_constant
        for g in d.vertices:
            assert 1.0 / tau + shipped * g >= settings.scalar("decay_rate") + d.gamma / 2.0 - 1e-6


def test_inertia_gain_is_negative_and_torque_gain_zero() -> None:
    d = design()
    # g < 0 (B's torque decelerates the turbine), so l < 0, like the book's -5.02e4.
    assert d[Phase.INERTIA].gain < 0.0
    # The torque-phase speed model (rigid shaft) is worse than the valve model: (15) is
    # smallest without the correction.
    assert d[Phase.TORQUE].gain == 0.0


def test_guard_rejects_an_unstable_gain(obs: SimpleNamespace) -> None:
    est = obs.Iss("B", 100.0, EstimatorContext())
    vertices = est.vertices[Phase.INERTIA]
    tau = est.model.valve_time_constant
    assert check_stability(est.gains[Phase.INERTIA], vertices, tau, 0.01) > 0.3
    with pytest.raises(ValueError, match="unstable"):
        check_stability(-5.0e4, vertices, tau, 0.01)
    config = EstimatorContext(options={"inertia_gain": -5.0e4})
    with pytest.raises(ConfigError, match="inertia-phase gain at 100 Hz"):
        obs.Iss("B", 100.0, config)
    # The same gain passes the guard at 1 kHz, where T_s (1/tau + l g) is ten times smaller.
    assert obs.Iss("B", 1000.0, config).gains[Phase.INERTIA] == -5.0e4


def test_options_and_clutches_are_checked(obs: SimpleNamespace) -> None:
    with pytest.raises(ConfigError, match="unknown key"):
        obs.Iss("B", 100.0, EstimatorContext(options={"gain": 1.0}))
    with pytest.raises(ConfigError, match="expected a float"):
        obs.Iss("B", 100.0, EstimatorContext(options={"torque_gain": "high"}))
    with pytest.raises(ConfigError, match="not one of"):
        obs.Smo("B", 100.0, EstimatorContext(options={"gains": "medium"}))
    with pytest.raises(ConfigError, match="not one of"):
        obs.Smo("B", 100.0, EstimatorContext(options={"readout": "equivalent"}))
    with pytest.raises(ConfigError, match="clutch B"):
        obs.Iss("A", 100.0, EstimatorContext())
    with pytest.raises(ConfigError, match="too slow"):
        obs.Valve("A", 20.0, EstimatorContext())
    assert BUILTIN["iss"].clutches == {"B"} and BUILTIN["smo"].clutches == {"B"}
    assert BUILTIN["valve"].clutches == {"A", "B"}
    assert obs.Iss.default_rate_hz == 100.0


# --- behaviour ------------------------------------------------------------------------------

def test_zero_gain_iss_is_the_valve_model(obs: SimpleNamespace) -> None:
    config = EstimatorContext(options={"inertia_gain": 0.0, "torque_gain": 0.0})
    iss, valve = obs.Iss("B", 100.0, config), obs.Valve("B", 100.0, EstimatorContext())
    rng = np.random.default_rng(3)
    w_c = 100.0
    for k in range(300):
        current = 0.3 if 50 <= k < 54 else (0.12 if k >= 54 else 0.0)
        w_t = w_c * (1.55 if k < 150 else max(1.0, 1.55 - 0.005 * (k - 150)))
        inputs = _inputs(current + rng.normal(0, 1e-3), 250.0, w_t, w_c)
        a, b = iss.step(inputs, k * 0.01), valve.step(inputs, k * 0.01)
        assert a.pressure == pytest.approx(b.pressure, abs=1e-6)


def test_smo_reads_out_its_pressure_state_or_the_injection(obs: SimpleNamespace) -> None:
    # Within a phase the read-out does not feed back: both observers keep the same P_hat
    # (a phase change restarts P_hat from the estimate, so the shift stays in its torque
    # phase here). The paper's full-order read-out is P_hat; the injection read-out departs
    # from it by the filtered injection over g.
    state = obs.Smo("B", 100.0, EstimatorContext())
    injection = obs.Smo("B", 100.0, EstimatorContext(options={"readout": "injection"}))
    assert (state.readout, injection.readout) == ("state", "injection")
    rng = np.random.default_rng(5)
    w_c, differed = 100.0, 0
    for k in range(300):
        current = 0.3 if 50 <= k < 54 else (0.12 if k >= 54 else 0.0)
        inputs = _inputs(current, 250.0, w_c * state.model.i_1 + rng.normal(0, 0.5), w_c)
        a, b = state.step(inputs, k * 0.01), injection.step(inputs, k * 0.01)
        assert state._p_hat == injection._p_hat
        assert a.pressure == pytest.approx(min(max(state._p_hat, 0.0), state.pressure_max), abs=1e-9)
        differed += abs(a.pressure - b.pressure) > 1e3
    assert state.phase is Phase.TORQUE and differed > 10


def test_outputs_stay_finite_on_adversarial_inputs(obs: SimpleNamespace) -> None:
    rng = np.random.default_rng(7)
    extremes = (0.0, -1.0, 1e-300, 1e300, -1e300, 6.5535, 16383.75 * math.pi / 30)
    for cls in (obs.Iss, obs.Smo, obs.Valve):
        est = cls("B", 100.0, EstimatorContext())
        t = 0.0
        for _ in range(400):
            values = [float(rng.choice(extremes)) if rng.random() < 0.5 else float(rng.uniform(-2e3, 2e3))
                      for _ in range(4)]
            t += float(rng.choice((0.01, 0.01, 0.3)))
            out = est.step(_inputs(*values), t)
            assert out.status in (Status.OK, Status.DEGRADED)
            assert math.isfinite(out.pressure) and math.isfinite(out.std)
            assert 0.0 <= out.pressure <= est.pressure_max


def test_long_gap_is_sub_stepped(obs: SimpleNamespace) -> None:
    # A 5 s gap at 100 Hz (T_s h/tau_v = 294 in one Euler step) is taken in 500 steps:
    # the estimate settles on the valve map instead of diverging. The speeds are those of
    # 1st gear, the torque phase, whose gain is 0.
    est = obs.Iss("B", 100.0, EstimatorContext())
    w_t = 120.0 * est.model.i_1
    est.step(_inputs(0.12, 250.0, w_t, 120.0), 0.0)
    out = est.step(_inputs(0.12, 250.0, w_t, 120.0), 5.0)
    assert est.phase is Phase.TORQUE
    assert out.pressure == pytest.approx(est.model.valve_target(0.12), rel=1e-6)


def _thresholds_and_ratio() -> tuple[PhaseThresholds, float]:
    return (PhaseThresholds.from_parameters(default_parameters("observers")),
            DrivelineModel.from_parameters().i_1)


def test_a_flare_starts_the_inertia_phase() -> None:
    # A lets go before B carries the turbine: the ratio rises above i_1 (the off-nominal
    # car's stronger engine does it). A no longer holds, so it is the inertia phase's model.
    thresholds, i_1 = _thresholds_and_ratio()
    flare, normal = ShiftPhaseDetector(thresholds, i_1), ShiftPhaseDetector(thresholds, i_1)
    w_c = 100.0
    for k in range(30):
        normal_ratio = i_1 * (1.0 + 0.002 * (-1) ** k)
        flare_ratio = normal_ratio if k < 20 else i_1 * (1.0 + 0.004 * (k - 17))
        a = flare.update(0.3, w_c * flare_ratio, w_c, 0.01)
        b = normal.update(0.3, w_c * normal_ratio, w_c, 0.01)
        expected = Phase.FILL if k < 10 else Phase.TORQUE
        assert b is expected
        assert a is (Phase.INERTIA if k >= 20 and flare_ratio > i_1 * (1.0 + thresholds.ratio_tolerance)
                     else expected)
    assert flare.phase is Phase.INERTIA


def test_the_tick_of_a_phase_change_runs_on_the_valve_model_alone(obs: SimpleNamespace) -> None:
    # The speeds since the previous sample straddle the change: the ISS estimate is the
    # valve model's on that tick (the torque phase's gain is 0), and the inertia gain acts
    # from the next sample on, on the speed change since the change. Before, that tick
    # applied the inertia gain to the whole straddling step, here 3 % of the ratio at once.
    iss, valve = obs.Iss("B", 100.0, EstimatorContext()), obs.Valve("B", 100.0, EstimatorContext())
    i_1, w_c = iss.model.i_1, 100.0
    phases, changed_at = [], None
    for k in range(40):
        w_t = w_c * (i_1 if k < 25 else i_1 * 0.97 - 0.2 * (k - 25))
        inputs = _inputs(0.3 if k < 3 else 0.14, 250.0, w_t, w_c)
        a, b = iss.step(inputs, k * 0.01), valve.step(inputs, k * 0.01)
        phases.append(iss.phase)
        if changed_at is None and iss.phase is Phase.INERTIA:
            changed_at = k
            assert a.pressure == pytest.approx(b.pressure, abs=1e-6)
            after_change = iss._z + iss._ly
            assert after_change == pytest.approx(a.pressure, abs=1e-6)
        elif changed_at is not None and k == changed_at + 1:
            assert abs(a.pressure - b.pressure) > 1e3
    assert changed_at == 25 and Phase.TORQUE in phases


def test_an_smo_outside_its_boundary_layer_reports_the_valve_models_std(obs: SimpleNamespace) -> None:
    # In the inertia phase the turbine decelerates faster than the nominal car's model
    # says: the small set's speed error leaves its boundary layer (|y - y_hat| >= Phi) and
    # P_hat is the valve model's plus a rate-bounded correction, so the std sent is at
    # least the valve model's. Inside the layer it is the phase's calibrated std; the ISS
    # observer, whose error its design bounds, keeps its phase std throughout.
    smo = obs.Smo("B", 100.0, EstimatorContext(options={"gains": "small"}))
    iss = obs.Iss("B", 100.0, EstimatorContext())
    settings = smo.settings
    layer_std, valve_std = (settings.scalar(n) for n in ("smo_small_std_inertia_phase", "std_valve_model"))
    i_1, w_c = smo.model.i_1, 100.0
    inside = outside = 0
    for k in range(60):
        w_t = w_c * (i_1 if k < 25 else i_1 * 0.97 - 0.004 * (k - 25)) - (15.0 if k >= 45 else 0.0)
        inputs = _inputs(0.3 if k < 3 else 0.14, 250.0, w_t, w_c)
        a, b = smo.step(inputs, k * 0.01), iss.step(inputs, k * 0.01)
        if smo.phase is not Phase.INERTIA:
            continue
        assert b.std == settings.scalar("std_inertia_phase")
        if smo.corrected():
            inside += 1
            assert a.std == layer_std
        else:
            outside += 1
            assert a.std >= valve_std > layer_std
    assert inside >= 3 and outside >= 20


# --- on the recorded shift log --------------------------------------------------------------

def _first(trace: object, phase: Phase) -> float:
    t, ph = np.asarray(trace.time), np.asarray(trace.phase)  # type: ignore[attr-defined]
    return float(t[np.argmax(ph == int(phase))])


def test_phase_detection_on_shift_log(shift_traces: dict[str, object], bench: ModuleType) -> None:
    windows = bench.phase_windows()
    iss = shift_traces["iss"]
    phases = np.asarray(iss.phase)  # type: ignore[attr-defined]
    assert set(np.unique(phases)) == {int(p) for p in Phase}
    # In order, each once: BEFORE, FILL, TORQUE, INERTIA, LOCKED.
    changes = phases[np.r_[True, np.diff(phases) != 0]]
    assert list(changes) == [int(p) for p in Phase]
    assert _first(iss, Phase.FILL) == pytest.approx(windows["fill"][0], abs=0.011)
    assert _first(iss, Phase.TORQUE) == pytest.approx(windows["fill"][0] + 0.1, abs=0.011)
    assert _first(iss, Phase.INERTIA) == pytest.approx(windows["inertia"][0], abs=0.04)
    # Mismatch shortens this draw's inertia phase; lock-up lies inside the scenario's window.
    assert windows["inertia"][0] + 0.1 < _first(iss, Phase.LOCKED) < windows["inertia"][1] + 0.04


def test_iss_accuracy_in_the_inertia_phase(shift_traces: dict[str, object], bench: ModuleType) -> None:
    window = bench.phase_windows()["inertia"]
    iss = bench.window_errors(shift_traces["iss"], window)
    valve = bench.window_errors(shift_traces["valve"], window)
    assert iss.rms <= 0.05
    assert iss.peak <= 0.7 * valve.peak
    assert iss.mean_abs <= 0.7 * valve.mean_abs
    for label in ("iss_paper", "smo", "smo_small"):
        e = bench.window_errors(shift_traces[label], window)
        assert math.isfinite(e.rms)


def test_speed_models_share_one_model_module(obs: SimpleNamespace) -> None:
    iss, smo = obs.Iss("B", 100.0, EstimatorContext()), obs.Smo("B", 100.0, EstimatorContext())
    for phase in SPEED_PHASES:
        assert iss.speed_models[phase] == smo.speed_models[phase]
        assert iss.vertices[phase] == smo.vertices[phase]
