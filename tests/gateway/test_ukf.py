"""Tests of the UKF and open-loop model estimators (gateway/estimators/ukf.py, model.py)."""

from __future__ import annotations

import math
from collections.abc import Callable
from types import MappingProxyType

import can
import cantools
import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from clutch_gateway.dbc import load_database
from clutch_gateway.gateway.config import GatewayConfig
from clutch_gateway.gateway.core import GatewayCore, estimator_context
from clutch_gateway.gateway.errors import ConfigError
from clutch_gateway.gateway.estimators.actuator_model import CLUTCH
from clutch_gateway.gateway.estimators.base import (
    ClutchInputs,
    Estimator,
    EstimatorContext,
    InputState,
    Measurement,
    Status,
)
from clutch_gateway.gateway.estimators.model import ModelEstimator
from clutch_gateway.gateway.estimators.registry import BUILTIN
from clutch_gateway.gateway.estimators.ukf import Mode, UkfEstimator, measure
from clutch_gateway.gateway.estimators.ukf_filterpy import CholeskySigmaPoints

from .conftest import RigFrames

SPEED = Measurement(0.0, InputState.OK, 0.0)


def inputs(current: float, ps4: float, *, ps4_state: InputState = InputState.OK) -> ClutchInputs:
    return ClutchInputs("A", Measurement(current, InputState.OK, 0.0), Measurement(ps4, ps4_state, 0.0),
                        SPEED, SPEED, SPEED)


def config(**ukf: float | str) -> EstimatorContext:
    return EstimatorContext(options=MappingProxyType(ukf))


def test_both_estimators_are_registered_for_both_clutches() -> None:
    for name in ("ukf", "model"):
        assert BUILTIN[name].clutches == frozenset({"A", "B"})
    assert UkfEstimator.default_rate_hz == 1000.0


def test_sigma_points_equal_filterpys() -> None:
    rng = np.random.default_rng(3)
    a = rng.normal(size=(6, 6))
    P = a @ a.T + 0.1 * np.eye(6)
    x = rng.normal(size=6)
    ours = CholeskySigmaPoints(6, alpha=1.0, beta=2.0, kappa=0.0)
    theirs = MerweScaledSigmaPoints(6, alpha=1.0, beta=2.0, kappa=0.0)
    np.testing.assert_allclose(ours.sigma_points(x, P), theirs.sigma_points(x, P), rtol=1e-13, atol=1e-14)
    with pytest.raises(np.linalg.LinAlgError):
        ours.sigma_points(x, -P)


def test_vectorised_step_equals_filterpys_per_sigma_point_loop() -> None:
    est = UkfEstimator("A", 1000.0, config(backend="filterpy"))
    f = est.filter
    plain = UnscentedKalmanFilter(dim_x=f._dim_x, dim_z=1, dt=1e-3, hx=measure, fx=est.propagate_point,
                                  points=MerweScaledSigmaPoints(f._dim_x, alpha=1.0, beta=2.0, kappa=0.0))
    plain.x, plain.P, plain.R = f.x.copy(), f.P.copy(), f.R.copy()
    rng = np.random.default_rng(4)
    for k in range(300):
        current = 0.3 if 50 <= k < 200 else 0.0
        z = np.array([min(1.2, 0.01 * max(k - 55, 0)) + rng.normal(0.0, 0.003)])
        for filt in (f, plain):
            filt.Q = np.diag(est._q_density * 1e-3)
            filt.predict(dt=1e-3, current=current)
            filt.update(z)
        # Exact for the same sigma points; the sigma points themselves differ by rounding
        # (two Cholesky codes), which the output-node solve (0.01 Pa tolerance) passes on.
        np.testing.assert_array_equal(
            est.propagate_sigmas(plain.sigmas_f, 1e-3, current),
            np.vstack([est.propagate_point(s, 1e-3, current) for s in plain.sigmas_f]))
        np.testing.assert_allclose(f.x, plain.x, rtol=0.0, atol=1e-7)
        np.testing.assert_allclose(f.P, plain.P, rtol=1e-5, atol=1e-9)


def test_covariance_stays_symmetric_positive_definite_under_noisy_inputs() -> None:
    est = UkfEstimator("A", 1000.0, EstimatorContext())
    rng = np.random.default_rng(5)
    current = 0.0
    for k in range(3000):
        if k % 150 == 0:
            current = float(rng.uniform(0.0, 0.35))
        ps4 = float(np.clip(6.5e6 * (current - 0.07), 0.0, 1.2e6) + rng.normal(0.0, 3e3))
        est.step(inputs(current + float(rng.normal(0.0, 1e-3)), ps4), 1.0 + k * 1e-3)
        P = est.filter.P
        assert np.array_equal(P, P.T) or np.max(np.abs(P - P.T)) <= 1e-9 * np.max(np.abs(P))
        assert np.linalg.eigvalsh(P)[0] > 0.0


@pytest.mark.parametrize("start", [
    {},
    {"initial_clutch_pressure": 1.0, "initial_output_pressure": 1.0, "initial_piston_position": 2.0},
    {"initial_clutch_pressure": 0.0, "initial_output_pressure": 0.0, "initial_pilot_pressure": 0.0},
])
@pytest.mark.parametrize(("current", "truth"), [(0.0, 0.0), (0.3, 1.2e6)])
def test_unknown_initial_state_converges(start: dict[str, float], current: float, truth: float) -> None:
    est = UkfEstimator("A", 1000.0, config(**start))
    rng = np.random.default_rng(6)
    out = None
    for k in range(300):
        out = est.step(inputs(current, truth + float(rng.normal(0.0, 3e3))), 1.0 + k * 1e-3)
    assert out is not None and out.status is Status.OK
    assert out.pressure == pytest.approx(truth, abs=0.02e6)
    assert out.std < 0.05e6


def test_finite_outputs_for_adversarial_finite_inputs() -> None:
    rng = np.random.default_rng(7)
    ctx = EstimatorContext()
    for est in (UkfEstimator("A", 1000.0, ctx), ModelEstimator("A", 1000.0, ctx)):
        now = 1.0
        for k in range(2000):
            now += 0.011 if k % 7 == 0 else 0.001
            current = float(rng.choice([0.0, -3.0, 0.3, 50.0, 1e6, float(rng.uniform(-1, 1))]))
            ps4 = float(rng.choice([0.0, -1e6, 1.2e6, 3e7, 1e12, float(rng.normal(0.5e6, 1e6))]))
            state = InputState.STALE if k % 97 == 0 else InputState.OK
            out = est.step(inputs(current, ps4, ps4_state=state), now)
            assert np.isfinite(out.pressure) and np.isfinite(out.std) and out.std >= 0.0
        assert est.stats.rejected_outputs == 0


def test_innovation_is_exposed_and_a_spike_is_gated() -> None:
    est = UkfEstimator("A", 1000.0, EstimatorContext())
    rng = np.random.default_rng(8)
    # Transducer noise: an exactly constant PS4 would be a frozen sensor.
    for k in range(300):
        est.step(inputs(0.0, float(rng.normal(0.0, 3e3))), 1.0 + k * 1e-3)
    out = est.step(inputs(0.0, 1.0e6), 1.3)
    assert est.gated and est.innovation == pytest.approx(1.0, abs=0.02)
    assert est.innovation**2 / est.innovation_variance > est.tuning.scalar("gate_nis")
    assert est.filter.x[3] < 0.01
    assert out.status is Status.DEGRADED and est.stats.nis_rejections == 1
    # One spike is not an inconsistent window: no fallback.
    assert est.stats.nis_alarms == 0 and est.mode is Mode.FILTER


def test_options_override_the_tuning_and_unknown_ones_are_errors() -> None:
    assert UkfEstimator("A", 1000.0, config(measurement_noise=0.01)).filter.R[0, 0] == pytest.approx(1e-4)
    with pytest.raises(ConfigError, match="unknown option"):
        UkfEstimator("A", 1000.0, config(process_noize=1.0))
    with pytest.raises(ConfigError, match="outside"):
        UkfEstimator("A", 1000.0, config(alpha=5.0))


# --- accuracy on recorded rig logs (the acceptance) -----------------------------

Log = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


@pytest.fixture(scope="module")
def rig_log(tmp_path_factory: pytest.TempPathFactory) -> Callable[[str, float, int], Log]:
    """Record a scenario as ``clutch-plant record --ideal`` does, decode clutch A: (t, current, PS4, PS3).

    The ideal rig: these bounds are the filter's on a plant of its own model's structure
    (the kiss point constant within the run, the line at 1.2 MPa); on the default rig,
    with its line, friction and drift (docs/rig-realism.md), the figures are benchmarks'.
    """
    from clutch_gateway.plant.effects import IDEAL
    from clutch_gateway.plant.recorder import record_scenario

    db = load_database()
    sol, prs = db.get_message_by_name("RIG_Solenoid"), db.get_message_by_name("RIG_PressuresA")

    def _log(scenario: str, mismatch: float, seed: int) -> Log:
        path = tmp_path_factory.mktemp("logs") / f"{scenario}.log"
        record_scenario(scenario, path, seed=seed, mismatch=mismatch, effects=IDEAL)
        t, cur, ps4, ps3 = [], [], [], []
        for msg in can.LogReader(str(path)):
            if msg.arbitration_id == sol.frame_id:
                t.append(msg.timestamp)
                cur.append(sol.decode(msg.data)["CurrentA"])
            elif msg.arbitration_id == prs.frame_id:
                v = prs.decode(msg.data)
                ps4.append(v["PS4"] * 1e6)
                ps3.append(v["PS3"] * 1e6)
        return np.asarray(t) - t[0], np.asarray(cur), np.asarray(ps4), np.asarray(ps3)

    return _log


def _rms_max(est: Estimator, log: Log) -> tuple[float, float]:
    t, cur, ps4, ps3 = log
    out = np.array([est.step(inputs(float(c), float(z)), 1.0 + float(tk)).pressure
                    for tk, c, z in zip(t, cur, ps4, strict=True)])
    err = (out - ps3)[t >= 0.2] / 1e6
    return float(np.sqrt(np.mean(err**2))), float(np.max(np.abs(err)))


@pytest.mark.parametrize("scenario", ["step", "sine"])
@pytest.mark.parametrize("mismatch", [0.0, 0.05])
def test_accuracy_on_recorded_logs(rig_log: Callable[[str, float, int], Log], scenario: str,
                                   mismatch: float) -> None:
    log = rig_log(scenario, mismatch, 0)
    ukf_rms, ukf_max = _rms_max(UkfEstimator("A", 1000.0, EstimatorContext()), log)
    model_rms, _ = _rms_max(ModelEstimator("A", 1000.0, EstimatorContext()), log)
    naive = (log[2] - log[3])[log[0] >= 0.2] / 1e6
    assert ukf_rms <= 0.02
    assert ukf_rms <= 0.25 * float(np.sqrt(np.mean(naive**2)))
    if mismatch > 0.0:
        # At exact parameters the open-loop model is itself within 0.01 MPa RMS on the sine.
        assert ukf_rms <= 0.7 * model_rms
    # On the sine under mismatch only with the kiss seen in PS4: predicted, it came 5-12 ms
    # early or late and the error reached 0.22 MPa (docs/estimators.md, "Kiss-point detection").
    assert ukf_max <= 0.1


def test_the_estimate_at_the_retracted_stop_is_never_above_the_output_pressure(
        rig_log: Callable[[str, float, int], Log]) -> None:
    # The first ms of a fill: the reduced model's spool opens 9 ms early, PS4 stays at 0,
    # and the update leaves a mean with p_c = 0.16 MPa on a piston still on its stop.
    t, cur, ps4, ps3 = rig_log("step", 0.0, 0)
    est = UkfEstimator("A", 1000.0, EstimatorContext())
    onset = []
    for tk, c, z, truth in zip(t, cur, ps4, ps3, strict=True):
        out = est.step(inputs(float(c), float(z)), 1.0 + float(tk))
        x = est.filter.x
        # Unless the release watch holds the floor: PS4 says that the rig's piston still retracts.
        if est.mode is Mode.FILTER and x[2] <= 1e-4 and not est.release_held:
            assert out.pressure <= x[1] * 1e6
        if 1.0 <= tk < 1.02:
            onset.append(abs(out.pressure - truth) / 1e6)
    # 0.084 MPa, one ms after the piston has left its stop; with the filter's own mean
    # as the estimate, 0.145 MPa.
    assert max(onset) <= 0.1


def _fill_time_ratio(seed: int) -> float:
    """The rig's fill time over the model's under --mismatch 0.05: swept volume / orifice-2 area."""
    from clutch_gateway.plant.parameters import load_parameter_sets
    from clutch_gateway.plant.rig import Rig
    from clutch_gateway.plant.scenario import load_scenario

    rig = Rig(load_scenario("step"), load_parameter_sets(), seed=seed, mismatch=0.05)
    nominal = load_parameter_sets()["hydraulics"]
    h = rig.hydraulics_a

    def ratio(name: str) -> float:
        return h.scalar(name) / nominal.scalar(name)

    return ratio("kiss_stroke") * ratio("piston_area") / ratio("orifice_2_diameter") ** 2


@pytest.mark.parametrize("seed", [0, 1])
def test_the_kiss_factor_learns_from_wide_open_fills_and_from_kisses_seen_in_regulated_ones(
        rig_log: Callable[[str, float, int], Log], seed: int) -> None:
    def learnt(scenario: str) -> tuple[float, float, int]:
        t, cur, ps4, _ = rig_log(scenario, 0.05, seed)
        est = UkfEstimator("A", 1000.0, EstimatorContext())
        for tk, c, z in zip(t, cur, ps4, strict=True):
            est.step(inputs(float(c), float(z)), 1.0 + float(tk))
        return float(est.filter.x[6]), float(np.sqrt(est.filter.P[6, 6])), est.stats.kiss_points

    # The step's fill runs with the inlet wide open: xi takes the rig's longer (seed 0,
    # 1.12) or shorter (seed 1, 0.90) fill, the part theta and p_s leave it, from PS4
    # through the filter; no kiss is left to be seen.
    truth = _fill_time_ratio(seed)
    xi, std, seen = learnt("step")
    assert (xi - 1.0) * (truth - 1.0) > 0.0 and abs(xi - 1.0) >= 0.5 * abs(truth - 1.0)
    assert std < 0.5 * 0.07
    assert seen == 0
    # The sine's four fills run with the valve regulating, where the filter holds xi:
    # each kiss is seen in PS4 instead, and xi is taken from where the piston was then.
    xi, std, seen = learnt("sine")
    assert seen == 4
    assert (xi - 1.0) * (truth - 1.0) > 0.0
    assert std < 0.5 * 0.07


# --- divergence: re-initialised, invalid until settled, counted ---------------------------


def _converged(est: UkfEstimator, rng: np.random.Generator, start: float = 1.0) -> float:
    """Step ``est`` on a noisy vented clutch until it has converged; return the next tick time."""
    now = start
    for _ in range(300):
        est.step(inputs(0.0, float(rng.normal(0.0, 3e3))), now)
        now += 1e-3
    assert est.mode is Mode.FILTER
    return now


def _keep(est: UkfEstimator) -> None:
    pass


#: A filter tuned so that one longest step without PS4 (MAX_STEP_INTERVAL, 1 s) takes the
#: trace of P past divergence_trace, while 1 ms steps keep it far below.
_LOOSE = {"divergence_trace": 2.0, "process_noise_pilot": 2.0}


def _nan_covariance(est: UkfEstimator) -> None:
    est.filter.P = np.full_like(est.filter.P, np.nan)


def _negative_covariance(est: UkfEstimator) -> None:
    est.filter.P = -np.eye(est.filter.P.shape[0])


def _nan_state(est: UkfEstimator) -> None:
    # An infinite one is no test: the model clips every sigma point into the physical set.
    est.filter.x = np.full_like(est.filter.x, np.nan)


@pytest.mark.parametrize(
    ("break_it", "gap", "options"),
    [
        pytest.param(_nan_covariance, 0.0, {}, id="non-finite covariance"),
        pytest.param(_negative_covariance, 0.0, {}, id="not positive definite"),
        pytest.param(_nan_state, 0.0, {}, id="non-finite state"),
        # An hour without PS4 (the estimator is not stepped while it is invalid),
        # integrated as one longest step: its process noise takes P past the bound.
        pytest.param(_keep, 3600.0, _LOOSE, id="trace beyond the bound"),
    ],
)
def test_a_diverged_filter_is_reinitialised_and_invalid_until_it_settles(
    break_it: Callable[[UkfEstimator], None], gap: float, options: dict[str, float]
) -> None:
    est = UkfEstimator("A", 1000.0, EstimatorContext(options=options))
    rng = np.random.default_rng(9)
    now = _converged(est, rng) + gap
    break_it(est)
    out = est.step(inputs(0.0, float(rng.normal(0.0, 3e3))), now)
    assert est.stats.reinits == 1 and est.mode is Mode.SETTLING
    assert out.status is Status.INVALID and np.isnan(out.pressure) and np.isnan(out.std)
    statuses = []
    for _ in range(300):
        now += 1e-3
        out = est.step(inputs(0.0, float(rng.normal(0.0, 3e3))), now)
        statuses.append(out.status)
    # Invalid while it converges again from the initial state, then ok; never "ok" before.
    settled = statuses.index(Status.OK)
    assert settled > 0 and set(statuses[:settled]) == {Status.INVALID}
    assert set(statuses[settled:]) == {Status.OK}
    assert out.pressure == pytest.approx(0.0, abs=0.02e6)
    assert est.stats.reinits == 1 and est.stats.rejected_outputs == 0


def test_divergence_reaches_the_bus_as_invalid_and_counted_never_as_an_exception(
    db: cantools.database.can.Database, rig: RigFrames
) -> None:
    cfg = GatewayConfig()
    est = UkfEstimator("A", 1000.0, estimator_context(cfg, "ukf"))
    model = ModelEstimator("B", 1000.0, estimator_context(cfg, "model"))
    core = GatewayCore(db, cfg, estimator_instances={"A": est, "B": model})
    rng = np.random.default_rng(10)
    estimate_a = db.get_message_by_name("TCU_EstimateA")
    health = db.get_message_by_name("TCU_EstimatorHealth")
    sent: list[can.Message] = []
    for k in range(400):
        t = 1.0 + k * 1e-3
        if k == 300:
            est.filter.P = np.full_like(est.filter.P, np.nan)
        vented = {"RIG_Solenoid": {"CurrentA": 0.0}, "RIG_PressuresA": {"PS4": float(rng.normal(0.0, 0.003))}}
        for msg in rig.tick(k, t - 1e-3, vented):
            core.on_frame(msg, msg.timestamp)
        sent.extend(core.tick(t))
    status = [estimate_a.decode(m.data, decode_choices=False)["Status"] for m in sent
              if m.arbitration_id == estimate_a.frame_id]
    assert status[299] == Status.OK and status[300] == Status.INVALID and status[-1] == Status.OK
    assert core.counts().reinits == 1 and core.counts().estimator_errors == 0 and not core.faults
    last = [health.decode(m.data) for m in sent if m.arbitration_id == health.frame_id][-1]
    assert last["Reinits"] == 1


@pytest.mark.parametrize("backend", ["compiled", "filterpy"])
def test_the_std_sent_adds_the_model_error_to_the_covariance(backend: str) -> None:
    # The filter's own covariance knows only its noises; the std a TCU receives carries the
    # calibrated model error on top (ukf.toml reported_model_std), in both backends alike.
    est = UkfEstimator("A", 1000.0, config(backend=backend))
    model_std = est.tuning.scalar("reported_model_std")
    assert model_std > 0.0
    rng = np.random.default_rng(11)
    for k in range(300):
        out = est.step(inputs(0.3, 1.2e6 + float(rng.normal(0.0, 3e3))), 1.0 + k * 1e-3)
        p_cc = float(est.filter.P[CLUTCH, CLUTCH]) * 1e12
        assert out.std == pytest.approx(math.sqrt(p_cc + (model_std * 1e6) ** 2), rel=1e-9)


@pytest.mark.parametrize("backend", ["compiled", "filterpy"])
def test_the_model_error_in_the_std_sent_does_not_hold_the_filter_in_init(backend: str) -> None:
    # With a reported model error above converged_std the std sent never falls below it:
    # the filter must still leave init on its own covariance.
    est = UkfEstimator("A", 1000.0, config(backend=backend, reported_model_std=0.08))
    assert est.tuning.scalar("converged_std") < 0.08
    rng = np.random.default_rng(12)
    for k in range(300):
        out = est.step(inputs(0.3, 1.2e6 + float(rng.normal(0.0, 3e3))), 1.0 + k * 1e-3)
    assert out.status is Status.OK
    assert out.std > 0.08e6
