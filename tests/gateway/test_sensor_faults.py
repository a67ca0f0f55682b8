"""PS4 faults injected by the rig: the UKF's innovation monitor detects them, the estimate
goes out flagged on the open-loop model, and the filter takes over again after the fault.

Each log is recorded as ``clutch-plant record --scenario S --mismatch M --seed N --fault
...`` writes it, cut short after the fault, and replayed through the gateway with clutch
A on the UKF and clutch B on the open-loop model (which keeps the replays quick). The
step (clutch A at 0.3 A from 1.0 to 2.0 s) puts the faults where they matter: at steady
pressure, across the release, during a fill. The measured figures are in docs/faults.md
("PS4 faults: what the UKF does").
"""

from __future__ import annotations

import io
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from clutch_gateway.dbc import load_database
from clutch_gateway.gateway.config import GatewayConfig, load_config
from clutch_gateway.gateway.core import GatewayCore, estimator_context
from clutch_gateway.gateway.estimators.base import ClutchInputs, Estimator, Source, Status, StepOutput
from clutch_gateway.gateway.estimators.ukf import UkfEstimator
from clutch_gateway.gateway.replay import ClutchSeries, ReplayResult, replay
from clutch_gateway.hil.demo import DemoSettings, run_demo
from clutch_gateway.plant.effects import IDEAL
from clutch_gateway.plant.frames import RigFramer
from clutch_gateway.plant.parameters import load_parameter_sets
from clutch_gateway.plant.recorder import record, record_scenario
from clutch_gateway.plant.rig import Rig
from clutch_gateway.plant.scenario import load_scenario

from ..hil.fake_time import FakeTime

MPA = 1.0e6
#: What an estimate that goes out ``ok`` while a fault is on must meet: 2.5 times the bound
#: test_ukf.py holds the UKF to on clean logs, for the fault's first samples, taken in
#: before the gate or the monitor can tell them from the clutch.
OK_BOUND = 0.25
#: The innovation monitor's window at 1 kHz (config.nis_window = 0.1 s): recovery takes a
#: whole window of consistent samples after the fault.
WINDOW = 0.1


@dataclass(frozen=True)
class Run:
    """A faulted log replayed: the result, clutch A's series and the gateway's own frames."""

    result: ReplayResult
    series: ClutchSeries
    frames: list[can.Message]

    @property
    def time(self) -> np.ndarray:
        """Scenario time of each tick, s."""
        return self.series.time - self.result.start

    def window(self, t0: float, t1: float) -> np.ndarray:
        return (self.time >= t0) & (self.time < t1)

    def error(self) -> np.ndarray:
        """|estimate - PS3| of clutch A, MPa (NaN where there is no estimate)."""
        return np.abs(self.series.pressure - self.series.ps3) / MPA

    def fallback(self) -> np.ndarray:
        return self.series.source == Source.MODEL

    def ok(self) -> np.ndarray:
        return self.series.status == Status.OK

    def first(self, mask: np.ndarray) -> float:
        """Scenario time of the first tick in ``mask``."""
        assert mask.any()
        return float(self.time[np.argmax(mask)])

    def last(self, mask: np.ndarray) -> float:
        assert mask.any()
        return float(self.time[len(mask) - 1 - np.argmax(mask[::-1])])

    def decoded(self, db: cantools.database.can.Database, name: str) -> list[dict[str, float]]:
        msg = db.get_message_by_name(name)
        return [
            msg.decode(m.data, decode_choices=False) for m in self.frames if m.arbitration_id == msg.frame_id
        ]


Replayer = Callable[..., Run]


@pytest.fixture(scope="module")
def replayed(tmp_path_factory: pytest.TempPathFactory) -> Replayer:
    """Record a scenario with fault ``specs`` on the ideal rig and replay it (cached per arguments).

    The ideal rig (``--ideal``): the error bounds around each fault are the filter's on a
    plant of its own model's structure, as in test_ukf.py's accuracy tests.
    """
    cache: dict[tuple[object, ...], Run] = {}
    db = load_database()

    def _run(
        *specs: str,
        duration: float,
        scenario: str = "step",
        mismatch: float = 0.05,
        seed: int = 0,
        estimator: str = "A=ukf,B=model",
        options: str = "",
    ) -> Run:
        key = (specs, duration, scenario, mismatch, seed, estimator, options)
        if key not in cache:
            work = tmp_path_factory.mktemp("ps4")
            log, out = work / "rig.log", work / "out.log"
            record_scenario(
                scenario, log, duration=duration, seed=seed, mismatch=mismatch, faults=specs, effects=IDEAL
            )
            config_file = work / "gateway.toml"
            config_file.write_text(f'estimator = "{estimator}"\n{options}', encoding="utf-8")
            result = replay(log, out, load_config({}, {}, config_file), db=db)
            with can.LogReader(str(out)) as reader:
                tcu = {m.frame_id for m in db.messages if m.name.startswith("TCU_")}
                frames = [m for m in reader if m.arbitration_id in tcu]
            cache[key] = Run(result, result.series["A"], frames)
        return cache[key]

    return _run


def _model_max_error(replayed: Replayer, t0: float, t1: float, duration: float) -> float:
    """Largest error of the open-loop ``model`` estimator on the clean log in [t0, t1), MPa."""
    clean = replayed(duration=duration, estimator="model")
    return float(np.nanmax(clean.error()[clean.window(t0, t1)]))


@pytest.mark.parametrize(
    ("scenario", "mismatch", "seed", "duration"),
    [("step", 0.05, 0, 2.6), ("step", 0.10, 2, 2.6), ("sine", 0.05, 0, 4.6)],
)
def test_clean_logs_raise_no_alarm(
    replayed: Replayer, scenario: str, mismatch: float, seed: int, duration: float
) -> None:
    # The step at 10 % mismatch, seed 2, comes closest to the bound of every clean log tried
    # (69 %, docs/estimators.md, "Faults"); the sine has the kiss watched for in each fill.
    run = replayed(duration=duration, scenario=scenario, mismatch=mismatch, seed=seed)
    stats = run.result.counts.clutches["A"]
    assert (stats.nis_alarms, stats.reinits) == (0, 0)
    assert not run.fallback().any()
    after = run.time >= 0.2
    assert np.all(run.series.status[after] == Status.OK)


def test_a_stuck_ps4_is_frozen_at_once_and_the_model_takes_over(
    replayed: Replayer, db: cantools.database.can.Database
) -> None:
    # Held at its last reading from 1.9 s, through the release at 2.0 s, until 2.2 s.
    run = replayed("stuck:ps4_a@1.9+0.3", duration=2.6)
    assert run.result.counts.clutches["A"].nis_alarms == 1
    fallback = run.fallback()
    # Twenty equal readings: 19 ms after the last true one.
    assert 1.9 < run.first(fallback) <= 1.925
    during = run.window(run.first(fallback), run.last(fallback))
    assert np.all(fallback[during]) and np.all(run.series.status[during] == Status.DEGRADED)
    # Following the stuck PS4 through the release would be 1.2 MPa wrong; the model from
    # the filter's last consistent state is no worse than the model alone on the clean log.
    assert np.nanmax(run.error()[during]) <= _model_max_error(replayed, 1.9, 2.3, 2.6)
    # Recovery a window after the sensor does; the filter then converges within 20 ms.
    assert 2.2 < run.last(fallback) <= 2.2 + WINDOW + 0.005
    assert np.all(run.ok()[run.window(run.last(fallback) + 0.02, 2.6)])
    assert np.nanmax(run.error()[run.window(2.35, 2.6)]) < 0.02
    assert np.nanmax(run.error()[run.ok()]) <= OK_BOUND
    # What a receiver of the frames sees: Source model with Status degraded, and the count.
    est = run.decoded(db, "TCU_EstimateA")
    assert {(int(e["Source"]), int(e["Status"])) for e in est if e["Source"] == Source.MODEL} == {
        (int(Source.MODEL), int(Status.DEGRADED))
    }
    assert run.decoded(db, "TCU_EstimatorHealth")[-1]["NisAlarms"] == 1


def test_a_stuck_ps4_is_seen_by_the_nis_test_when_the_pressure_moves(replayed: Replayer) -> None:
    # Without the frozen-signal check only the innovations can tell: nothing is wrong while
    # the pressure holds still, and the release at 2.0 s shows it.
    run = replayed("stuck:ps4_a@1.9+0.3", duration=2.6, options="[options.ukf]\nfrozen_samples = 0\n")
    assert run.result.counts.clutches["A"].nis_alarms == 1
    fallback = run.fallback()
    detected = run.first(fallback)
    assert 2.0 < detected <= 2.04
    assert np.all(run.ok()[run.window(1.9, 2.0)])
    # The price of the 27 ms it takes: the filter follows the stuck sensor meanwhile.
    assert 0.2 < np.nanmax(run.error()[run.window(2.0, detected)]) < 0.35
    during = run.window(detected, run.last(fallback))
    assert np.nanmax(run.error()[during]) <= _model_max_error(replayed, 2.0, 2.3, 2.6)
    assert 2.2 < run.last(fallback) <= 2.2 + WINDOW + 0.005
    assert np.nanmax(run.error()[run.window(2.35, 2.6)]) < 0.02


def test_a_stuck_ps4_through_a_fill_is_bounded_by_the_model(replayed: Replayer) -> None:
    # Stuck near 0 from 0.9 s while the clutch fills at 1.0 s: the filter would believe it
    # empty (1.2 MPa wrong); the model fills it.
    run = replayed("stuck:ps4_a@0.9+0.4", duration=1.6)
    fallback = run.fallback()
    assert 0.9 < run.first(fallback) <= 0.925
    during = run.window(run.first(fallback), run.last(fallback))
    assert np.nanmax(run.error()[during]) <= _model_max_error(replayed, 0.9, 1.4, 2.6)
    assert 1.3 < run.last(fallback) <= 1.3 + WINDOW + 0.005
    assert np.nanmax(run.error()[run.ok()]) <= OK_BOUND


def test_a_drifting_ps4_is_detected_once_the_filter_cannot_explain_it(
    replayed: Replayer, db: cantools.database.can.Database
) -> None:
    # 1 MPa/s from 1.3 s for 0.5 s, while the valve is fully open (PS4 = line pressure).
    run = replayed("drift:ps4_a=1MPa/s@1.3+0.5", duration=2.6)
    stats = run.result.counts.clutches["A"]
    assert stats.nis_alarms == 1
    fallback = run.fallback()
    detected = run.first(fallback)
    # The filter explains the drift as a rising line pressure until its estimate reaches
    # the physical limit (1.4 MPa), 0.25 s in: the drift is then 0.25 MPa.
    assert 1.45 < detected < 1.65
    assert np.nanmax(run.error()[run.window(1.3, detected)]) <= 0.2
    during = run.window(detected, run.last(fallback))
    assert np.nanmax(run.error()[during]) <= 0.3
    # The model keeps the line pressure learnt from the drifted sensor, so it disagrees
    # with the healed one until the release takes both to tank pressure.
    assert 2.0 < run.last(fallback) <= 2.0 + 2 * WINDOW
    assert np.all(run.ok()[run.window(run.last(fallback) + 0.02, 2.6)])
    assert np.nanmax(run.error()[run.window(2.4, 2.6)]) < 0.02
    assert np.nanmax(run.error()[run.ok()]) <= OK_BOUND
    assert run.decoded(db, "TCU_EstimatorHealth")[-1]["NisAlarms"] == 1


def test_a_ps4_spike_is_gated_not_an_alarm(replayed: Replayer, db: cantools.database.can.Database) -> None:
    # One sample 0.3 MPa off at 1.5 s (engaged, PS4 at line pressure).
    run = replayed("spike:ps4_a=0.3MPa@1.5", duration=1.8)
    stats = run.result.counts.clutches["A"]
    assert (stats.nis_rejections, stats.nis_alarms) == (1, 0)
    flagged = run.window(1.2, 1.8) & ~run.ok()
    assert np.count_nonzero(flagged) == 1 and 1.5 <= run.first(flagged) < 1.502
    assert not run.fallback().any()
    # The estimate does not notice: it stays as close as on the clean log.
    clean = replayed(duration=2.6)
    near = run.window(1.45, 1.6)
    assert np.nanmax(np.abs(run.series.pressure[near] - clean.series.pressure[clean.window(1.45, 1.6)])) < 2e3
    assert run.decoded(db, "TCU_EstimatorHealth")[-1]["NisRejections"] == 1


def test_a_spiking_ps4_is_an_alarm_and_recovers(replayed: Replayer) -> None:
    # Fifteen spikes 4 ms apart from 1.5 s: each one alone is gated, together they are a
    # sensor that cannot be trusted.
    specs = tuple(f"spike:ps4_a=0.3MPa@{1.5 + 0.004 * k:.3f}" for k in range(15))
    run = replayed(*specs, duration=1.9)
    stats = run.result.counts.clutches["A"]
    assert stats.nis_alarms == 1 and stats.nis_rejections >= 10
    fallback = run.fallback()
    assert 1.5 < run.first(fallback) < 1.556
    last_spike = 1.5 + 0.004 * 14
    assert last_spike < run.last(fallback) <= last_spike + WINDOW + 0.005
    assert np.nanmax(run.error()[run.window(1.5, 1.9)]) < 0.05


def test_a_ps4_held_far_off_never_goes_out_ok_before_the_alarm(replayed: Replayer) -> None:
    # Held at 0.6 MPa from 1.5 s while the valve is open (PS4 = 1.25 MPa): the gate skips
    # three samples, must take the fourth in (a real transient is not a spike), and the
    # alarm comes a few of those later.
    run = replayed("stuck:ps4_a=0.6MPa@1.5+0.3", duration=2.6)
    assert run.result.counts.clutches["A"].nis_alarms == 1
    fallback = run.fallback()
    detected = run.first(fallback)
    assert 1.5 < detected <= 1.52
    before = run.window(1.5005, detected)
    assert np.all(run.series.status[before] == Status.DEGRADED)
    # The samples taken in pulled the estimate 0.1-0.23 MPa off; none of that went out ok.
    assert np.nanmax(run.error()[before]) > 0.1
    assert np.nanmax(run.error()[run.window(detected, 1.8)]) < 0.02

class _Exploding(Estimator):
    source = Source.ISS

    def _step(self, inputs: ClutchInputs, dt: float) -> StepOutput:
        raise FloatingPointError("overflow in the observer")


def test_an_estimator_raising_leaves_the_ukf_on_the_other_clutch_running(
    tmp_path: Path, db: cantools.database.can.Database
) -> None:
    log = tmp_path / "rig.log"
    record(Rig(load_scenario("step"), load_parameter_sets(), seed=0, mismatch=0.05), RigFramer(db), log, 1.4)
    cfg = GatewayConfig()
    ukf = UkfEstimator("A", 1000.0, estimator_context(cfg, "ukf"))
    exploding = _Exploding("B", 1000.0, estimator_context(cfg, "x"))
    core = GatewayCore(db, cfg, estimator_instances={"A": ukf, "B": exploding})
    out = tmp_path / "out.log"
    result = replay(log, out, cfg, core=core)
    a, b = result.series["A"], result.series["B"]
    after = a.time - result.start >= 0.2
    assert np.all(a.status[after] == Status.OK)
    # Clutch A's estimates are exactly those of a run in which clutch B's estimator works.
    healthy = replay(log, None, load_config({"estimator": "A=ukf,B=model"}, {}, None), db=db).series["A"]
    np.testing.assert_array_equal(a.pressure, healthy.pressure)
    np.testing.assert_array_equal(a.status, healthy.status)
    assert np.all(b.status[1:] == Status.INVALID) and np.all(np.isnan(b.pressure))
    assert result.counts.estimator_errors == 1 and "FloatingPointError" in core.faults["B"]
    health = db.get_message_by_name("TCU_GatewayHealth")
    with can.LogReader(str(out)) as reader:
        last = [health.decode(m.data) for m in reader if m.arbitration_id == health.frame_id][-1]
    assert last["EstimatorErrors"] == 1


def test_live_on_the_virtual_bus_a_stuck_ps4_falls_back(
    tmp_path: Path, db: cantools.database.can.Database
) -> None:
    # The rig and the gateway in one 1 kHz loop on python-can's virtual bus (the demo), the
    # rig's PS4 stuck from 0.9 s through the fill. The loop runs on an injected clock: on
    # the wall clock a loaded machine skips whole stretches of ticks (once 1577 of 1600),
    # and what is judged here is the fallback, not the machine's schedule.
    fake = FakeTime()
    result = run_demo(
        DemoSettings(
            duration=1.6,
            out_dir=tmp_path,
            scenario="step",
            estimator="A=ukf,B=model",
            seed=0,
            faults=("stuck:ps4_a@0.9+0.4",),
        ),
        out=io.StringIO(),
        clock=fake.clock,
        sleep=fake.sleep,
    )
    assert result.counts.nis_alarms >= 1
    est = db.get_message_by_name("TCU_EstimateA")
    health = db.get_message_by_name("TCU_EstimatorHealth")
    with can.LogReader(str(result.capture)) as reader:
        frames = list(reader)
    mine = [m for m in frames if m.arbitration_id == est.frame_id]
    live = [(m.timestamp, est.decode(m.data, decode_choices=False)) for m in mine]
    on_model = [t for t, v in live if v["Source"] == Source.MODEL]
    # Frozen at 0.92 s in a replay; the fill at 1.0 s would show it to the NIS test by 1.03 s.
    assert on_model and 0.9 < on_model[0] < 1.05
    assert all(v["Status"] == Status.DEGRADED for _, v in live if v["Source"] == Source.MODEL)
    assert max(t for t, v in live if v["Source"] == Source.UKF and v["Status"] == Status.OK) > 1.45
    counts = [health.decode(m.data)["NisAlarms"] for m in frames if m.arbitration_id == health.frame_id]
    assert counts[-1] == result.counts.nis_alarms


def test_a_ps4_spike_in_a_regulated_fill_is_not_taken_for_the_kiss(replayed: Replayer) -> None:
    # 60 kPa at 0.72 s, 30 ms before the kiss: under the gate (10 sigma of a fill's
    # prediction, 0.1 MPa), and as high as a kiss's step in the detector's fitted height.
    clean = replayed(duration=2.0, scenario="sine")
    run = replayed("spike:ps4_a=0.06MPa@0.72", duration=2.0, scenario="sine")
    assert run.result.counts.clutches["A"].kiss_points == clean.result.counts.clutches["A"].kiss_points == 2
    after = run.time >= 0.2
    assert np.nanmax(run.error()[after]) <= 0.1


def test_a_ps4_offset_in_a_regulated_fill_costs_that_fill_only(replayed: Replayer) -> None:
    # 30 kPa from 0.72 s to 1.22 s: in PS4 alone a step like the kiss's, seen as the kiss
    # 30 ms early. The next fill's kiss is seen again, not predicted from that one.
    run = replayed("offset:ps4_a=0.03MPa@0.72+0.5", duration=2.0, scenario="sine")
    assert run.result.counts.clutches["A"].kiss_points == 2
    first, second = run.window(0.7, 0.8), run.window(1.6, 1.9)
    # 0.44 MPa at the false kiss (0.26 with the kiss predicted); 0.05 in the next fill
    # (0.14 when the false kiss's xi was kept as known, and the next kiss moved the piston).
    assert np.nanmax(run.error()[first]) > 0.3
    assert np.nanmax(run.error()[second]) <= 0.1


def test_a_fill_that_never_kisses_keeps_its_kiss_point_ahead_of_the_piston(replayed: Replayer) -> None:
    # PS4 drifting up at zero current (1 MPa/s from 0.3 s) looks like a regulated fill
    # whose kiss never comes: the model's piston strokes on to the held kiss point, up to
    # kiss_gain_max. Had the hold fallen back to xi there, the pack would have been
    # compressed at once: an estimate of 0.80 MPa with PS4 at 0.33.
    run = replayed("drift:ps4_a=1MPa/s@0.3+0.5", duration=1.0)
    filtering = run.window(0.3, 0.8) & (run.series.source == Source.UKF)
    assert filtering.any()
    excess = (run.series.pressure - run.series.ps4)[filtering] / MPA
    assert np.nanmax(excess) <= 0.05
