"""One gateway tick: estimates and status encoded, sealed, never better than their inputs."""

from __future__ import annotations

import itertools
from typing import Any

import can
import cantools
import numpy as np
import pytest

from clutch_gateway.dbc import dbc_path
from clutch_gateway.dbc.codec import MessageCodec
from clutch_gateway.gateway.config import GatewayConfig
from clutch_gateway.gateway.core import GatewayCore, GatewayState, estimator_context
from clutch_gateway.gateway.e2e import E2EReceiver, E2EStatus
from clutch_gateway.gateway.estimators.base import ClutchInputs, Estimator, Source, Status, StepOutput
from clutch_gateway.gateway.estimators.registry import EstimatorSpec, Registry

from .conftest import RIG_ORDER, EchoPS4, RigFrames, corrupted

PERIOD = 1e-3


class Exploding(Estimator):
    source = Source.ISS

    def _step(self, inputs: ClutchInputs, dt: float) -> StepOutput:
        raise np.linalg.LinAlgError("leading minor not positive definite")


class HugeStd(Estimator):
    source = Source.SMO
    requires = frozenset({"ps4"})

    def _step(self, inputs: ClutchInputs, dt: float) -> StepOutput:
        return StepOutput(inputs.ps4.value, 10e6)


def _core(
    db: cantools.database.can.Database,
    a: type[Estimator] = EchoPS4,
    b: type[Estimator] = EchoPS4,
    **config: Any,
) -> GatewayCore:
    cfg = GatewayConfig(**config)
    ctx = estimator_context(cfg, "test")
    return GatewayCore(db, cfg, estimator_instances={"A": a("A", 1000.0, ctx), "B": b("B", 1000.0, ctx)})


def _run(
    core: GatewayCore, rig: RigFrames, n: int, t0: float = 1.0, feed_until: int | None = None
) -> list[can.Message]:
    sent: list[can.Message] = []
    for k in range(n):
        t = t0 + k * PERIOD
        if feed_until is None or k < feed_until:
            for msg in rig.tick(k, t - PERIOD):
                core.on_frame(msg, msg.timestamp)
        sent.extend(core.tick(t))
    return sent


def _by_name(
    db: cantools.database.can.Database, sent: list[can.Message], name: str
) -> list[dict[str, float]]:
    msg = db.get_message_by_name(name)
    return [msg.decode(m.data, decode_choices=False) for m in sent if m.arbitration_id == msg.frame_id]


def test_fresh_inputs_give_ok_estimates_with_their_own_counters(
    db: cantools.database.can.Database, rig: RigFrames
) -> None:
    core = _core(db)
    sent = _run(core, rig, 20)
    for clutch, ps4 in (("A", 0.8), ("B", 0.35)):
        name = f"TCU_Estimate{clutch}"
        frames = [m for m in sent if m.arbitration_id == db.get_message_by_name(name).frame_id]
        decoded = _by_name(db, sent, name)
        assert len(frames) == 20
        assert [d["Status"] for d in decoded[1:]] == [int(Status.OK)] * 19
        assert decoded[-1]["ClutchPressure"] == pytest.approx(ps4, abs=1e-4)
        assert decoded[-1]["ClutchPressureStd"] == pytest.approx(1e-3, abs=1e-4)
        assert decoded[-1]["Source"] == int(Source.MODEL)
        rx = E2EReceiver(MessageCodec(db.get_message_by_name(name)).data_id)
        assert [rx.check(m.data) for m in frames][1:] == [E2EStatus.OK] * 19
    assert core.state is GatewayState.RUNNING


def test_stale_inputs_degrade_then_invalidate(db: cantools.database.can.Database, rig: RigFrames) -> None:
    core = _core(db, timeout_periods=5)
    sent = _run(core, rig, 40, feed_until=10)
    status = [d["Status"] for d in _by_name(db, sent, "TCU_EstimateA")]
    # The last PS4 frame is stamped 0.9 ms before tick 9: timed out from tick 14 (>= 5 ms),
    # invalid from tick 19 (>= 10 ms).
    assert status[1:14] == [int(Status.OK)] * 13
    assert status[14:19] == [int(Status.DEGRADED)] * 5
    assert status[19:] == [int(Status.INVALID)] * 21
    invalid = _by_name(db, sent, "TCU_EstimateA")[-1]
    assert invalid["ClutchPressure"] == 0.0 and invalid["ClutchPressureStd"] == pytest.approx(6.5535)
    assert core.state is GatewayState.DEGRADED


def test_before_any_input_the_estimates_are_init(db: cantools.database.can.Database) -> None:
    core = _core(db)
    decoded = _by_name(db, core.tick(1.0), "TCU_EstimateB")
    assert decoded[0]["Status"] == int(Status.INIT)
    assert core.state is GatewayState.STARTING


def test_status_frame_carries_the_counts(db: cantools.database.can.Database, rig: RigFrames) -> None:
    core = _core(db)
    for k in range(3):
        core.on_frame(corrupted(rig.frame("RIG_Solenoid", 1.0)), 1.0 + k * 1e-4)
    core.on_frame(rig.frame("RIG_Speeds", 1.0, counter=7), 1.0)
    core.on_frame(rig.frame("RIG_Speeds", 1.0, counter=7), 1.0)
    core.on_frame(rig.frame("RIG_Speeds", 1.0, counter=2), 1.0)
    core.count_overruns(7)
    core.tick(1.0)
    sent = core.tick(1.1)
    (status,) = _by_name(db, sent, "TCU_GatewayStatus")
    # The speeds last accepted at 1.0 have timed out (50 ms) by 1.1.
    assert (status["CrcErrors"], status["CounterErrors"], status["Timeouts"], status["Overruns"]) == (
        3,
        2,
        1,
        7,
    )
    assert status["State"] == int(GatewayState.STARTING)
    core.count_overruns(5000)
    (status,) = _by_name(db, core.tick(1.2), "TCU_GatewayStatus")
    assert status["Overruns"] == 4095
    (final,) = _by_name(db, [core.stop(1.25)], "TCU_GatewayStatus")
    assert final["State"] == int(GatewayState.STOPPING)


def test_status_every_period_on_an_absolute_schedule(db: cantools.database.can.Database) -> None:
    core = _core(db)
    status_id = db.get_message_by_name("TCU_GatewayStatus").frame_id
    times = [1.0 + k * PERIOD for k in range(351) if k not in (100, 101)]  # two ticks skipped
    stamps = [m.timestamp for t in times for m in core.tick(t) if m.arbitration_id == status_id]
    assert stamps == pytest.approx([1.0, 1.102, 1.2, 1.3])


def test_a_tick_run_late_steps_the_estimators_and_seals_nothing(
    db: cantools.database.can.Database, rig: RigFrames
) -> None:
    # Ticks 100 and 101 are run late, unsent: their estimates are stepped, no frame is
    # sealed (the E2E counters of the frames sent run on without a gap, which a receiver
    # would count as lost frames), and the status slot due at tick 100 goes out with the
    # next tick sent, as after ticks skipped outright.
    core = _core(db)
    status_id = db.get_message_by_name("TCU_GatewayStatus").frame_id
    est_a = db.get_message_by_name("TCU_EstimateA")
    sent: list[can.Message] = []
    for k in range(351):
        t = 1.0 + k * PERIOD
        for msg in rig.tick(k, t - PERIOD):
            core.on_frame(msg, msg.timestamp)
        late = k in (100, 101)
        out = core.tick(t, send=not late)
        if late:
            assert out == []
            assert core.estimators["A"].stats.steps == k + 1
        sent.extend(out)
    stamps = [m.timestamp for m in sent if m.arbitration_id == status_id]
    assert stamps == pytest.approx([1.0, 1.102, 1.2, 1.3])
    counters = [est_a.decode(m.data)["Counter"] for m in sent if m.arbitration_id == est_a.frame_id]
    assert len(counters) == 349
    assert {(b - a) % 16 for a, b in itertools.pairwise(counters)} == {1}


def test_one_estimator_raising_leaves_the_other_running(
    db: cantools.database.can.Database, rig: RigFrames
) -> None:
    core = _core(db, b=Exploding)
    sent = _run(core, rig, 10)
    assert [d["Status"] for d in _by_name(db, sent, "TCU_EstimateB")][1:] == [int(Status.INVALID)] * 9
    assert [d["Source"] for d in _by_name(db, sent, "TCU_EstimateB")][-1] == int(Source.ISS)
    assert [d["Status"] for d in _by_name(db, sent, "TCU_EstimateA")][1:] == [int(Status.OK)] * 9
    assert core.counts().estimator_errors == 1
    assert "LinAlgError" in core.faults["B"]
    assert core.state is GatewayState.DEGRADED
    both = _core(db, a=Exploding, b=Exploding)
    _run(both, rig, 2)
    assert both.state is GatewayState.FAULT


def test_values_outside_the_dbc_range_are_clamped_and_counted(
    db: cantools.database.can.Database, rig: RigFrames
) -> None:
    core = _core(db, b=HugeStd)
    sent = _run(core, rig, 3)
    assert _by_name(db, sent, "TCU_EstimateB")[-1]["ClutchPressureStd"] == pytest.approx(6.5535)
    assert core.counts().range_clamps == 3


def test_rig_order_fixture_matches_the_dbc(db: cantools.database.can.Database) -> None:
    ids = [db.get_message_by_name(n).frame_id for n in RIG_ORDER]
    assert ids == sorted(ids)


def test_value_tables_match_the_dbc(db: cantools.database.can.Database) -> None:
    est = db.get_message_by_name("TCU_EstimateA")
    for sig, enum_type in (("Source", Source), ("Status", Status)):
        choices = {int(k): str(v) for k, v in est.get_signal_by_name(sig).choices.items()}
        assert choices == {int(e): e.name.lower() for e in enum_type}
    state = db.get_message_by_name("TCU_GatewayStatus").get_signal_by_name("State").choices
    assert {int(k): str(v) for k, v in state.items()} == {int(e): e.name.lower() for e in GatewayState}


def test_a_slower_estimator_steps_and_sends_on_every_nth_tick(
    db: cantools.database.can.Database, rig: RigFrames, registry: Registry
) -> None:
    # The rate is the registry's, not read off the class (EchoPS4 says 1 kHz).
    own = registry.with_specs(EstimatorSpec("slow_echo", EchoPS4, frozenset({"B"}), rate_hz=100.0))
    cfg = GatewayConfig(estimators={"A": "echo", "B": "slow_echo"}, rate_hz=1000.0)
    core = GatewayCore(db, cfg, registry=own)
    assert core.estimators["B"].rate_hz == 100.0
    sent: dict[int, int] = {}
    for k in range(50):
        for msg in rig.tick(k, k / 1000):
            core.on_frame(msg, msg.timestamp)
        for msg in core.tick(k / 1000 + 0.0005):
            sent[msg.arbitration_id] = sent.get(msg.arbitration_id, 0) + 1
    assert sent[db.get_message_by_name("TCU_EstimateA").frame_id] == 50
    assert sent[db.get_message_by_name("TCU_EstimateB").frame_id] == 5


class _Counting(EchoPS4):
    """Test estimator: every step counts something different, and one output is garbage."""

    def _step(self, inputs: ClutchInputs, dt: float) -> StepOutput:
        s = self.stats
        s.covariance_repairs += 1
        s.nis_rejections += 2
        s.nis_alarms += 3
        s.reinits += 5
        # Below zero: the base clamps it to the physical range, once per step but the NaN one.
        return StepOutput(float("nan") if s.steps == 10 else -1.0, 1e3)


class _HugeThenRaising(HugeStd):
    def _step(self, inputs: ClutchInputs, dt: float) -> StepOutput:
        if self.stats.steps > 50:
            raise ZeroDivisionError("in the observer")
        return super()._step(inputs, dt)


def test_the_health_frames_carry_every_count(db: cantools.database.can.Database, rig: RigFrames) -> None:
    core = _core(db, a=_Counting, b=_HugeThenRaising)
    for k in range(2):
        short = rig.frame("RIG_PressuresB", 1.0 + k * 1e-4)
        short.data, short.dlc = short.data[:6], 6
        core.on_frame(short, short.timestamp)
    sent = _run(core, rig, 101)
    gw = _by_name(db, sent, "TCU_GatewayHealth")
    est = _by_name(db, sent, "TCU_EstimatorHealth")
    assert len(gw) == len(est) == len(_by_name(db, sent, "TCU_GatewayStatus")) == 2
    c = core.counts()
    assert (c.inputs.malformed, c.range_clamps, c.physical_clamps) == (2, 50, 100)
    assert (c.estimator_errors, c.rejected_outputs) == (1, 1)
    assert gw[-1] == {"CRC": gw[-1]["CRC"], "Counter": 1, "Malformed": 2, "RangeClamps": 50,
                      "PhysicalClamps": 100, "EstimatorErrors": 2}
    assert (c.covariance_repairs, c.nis_rejections, c.nis_alarms, c.reinits) == (101, 202, 303, 505)
    assert {k: est[-1][k] for k in ("CovarianceRepairs", "NisRejections", "NisAlarms", "Reinits")} == {
        "CovarianceRepairs": 101, "NisRejections": 202, "NisAlarms": 303, "Reinits": 505}
    assert c.clutches["A"].reinits == 505 and c.clutches["B"].reinits == 0
    # Counts saturate at the signals' 4095, as TCU_GatewayStatus's do.
    core.estimators["A"].stats.reinits = 10_000
    (last,) = _by_name(db, core.tick(1.2), "TCU_EstimatorHealth")
    assert last["Reinits"] == 4095


def test_every_frame_is_a_classic_standard_frame_stamped_at_its_tick(
    db: cantools.database.can.Database, rig: RigFrames
) -> None:
    cfg = GatewayConfig()
    ctx = estimator_context(cfg, "test")
    echoes = {c: EchoPS4(c, 1000.0, ctx) for c in ("A", "B")}
    core = GatewayCore(db, cfg, estimator_instances=echoes, channel="can1")
    for k in range(3):
        for msg in rig.tick(k, 1.0 + (k - 1) * PERIOD):
            core.on_frame(msg, msg.timestamp)
        now = 1.0 + k * PERIOD
        sent = core.tick(now)
        assert len(sent) == (5 if k == 0 else 2)
        for m in sent:
            assert (m.timestamp, m.channel, m.dlc, len(m.data)) == (now, "can1", 8, 8)
            assert not (m.is_extended_id or m.is_remote_frame or m.is_error_frame or m.is_fd or m.is_rx)
            assert not (m.bitrate_switch or m.error_state_indicator)
            assert isinstance(m.data, bytearray)
            assert m.arbitration_id in {msg.frame_id for msg in db.messages if msg.senders == ["TCU"]}


def test_a_contract_whose_estimate_signals_differ_is_refused() -> None:
    # The estimate frames are packed from values in the order of ESTIMATE_SIGNALS: a DBC
    # that names or orders them otherwise must stop the gateway at start-up.
    head, tail = dbc_path().read_text().split("BO_ 513 ", 1)
    renamed = head.replace(" SG_ Source :", " SG_ Origin :") + "BO_ 513 " + tail
    text = renamed.replace("512 Source", "512 Origin")
    other = cantools.database.load_string(text, database_format="dbc", strict=True)
    assert isinstance(other, cantools.database.can.Database)
    with pytest.raises(ValueError, match=r"TCU_EstimateA: DBC signals .*'Origin'.* differ from"):
        _core(other)


def test_a_contract_whose_health_signals_differ_is_refused() -> None:
    # The health frames are packed from the counts by signal name: a DBC that names one
    # otherwise must stop the gateway at start-up, not on the first status tick.
    text = dbc_path().read_text().replace(" SG_ Reinits :", " SG_ Restarts :")
    text = text.replace("530 Reinits", "530 Restarts")
    other = cantools.database.load_string(text, database_format="dbc", strict=True)
    assert isinstance(other, cantools.database.can.Database)
    with pytest.raises(ValueError, match=r"TCU_EstimatorHealth: DBC signals .*'Restarts'.* differ from"):
        _core(other)


@pytest.mark.parametrize("control", [None, "engage-disengage"])
def test_tick_frames_are_the_frames_of_tick_without_their_messages(
    db: cantools.database.can.Database, rig: RigFrames, control: str | None
) -> None:
    # Two cores on the same inputs, late ticks and a silence included: tick_frames gives
    # each frame tick sends, as (ID, payload), and tick's messages are those frames.
    plain = _core(db, control=control, status_period=0.01)
    frames = _core(db, control=control, status_period=0.01)
    plain.channel = frames.channel = "vcan3"
    sent: list[can.Message] = []
    raw: list[tuple[float, int, bytes]] = []
    for k in range(120):
        t = 1.0 + k * PERIOD
        if not 40 <= k < 70:
            for msg in rig.tick(k, t - PERIOD):
                plain.on_frame(msg, msg.timestamp)
                frames.on_frame(msg, msg.timestamp)
        send = k % 17 != 5
        sent.extend(plain.tick(t, send=send))
        raw.extend((t, fid, payload) for fid, payload in frames.tick_frames(t, send=send))
    names = ("TCU_EstimateA", "TCU_GatewayStatus", "TCU_EstimatorHealth")
    assert {m.arbitration_id for m in sent} >= {db.get_message_by_name(n).frame_id for n in names}
    assert [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in sent] == raw
    for m in sent:
        assert (m.channel, m.dlc, m.is_extended_id, m.is_rx) == ("vcan3", len(m.data), False, False)
        assert not (m.is_remote_frame or m.is_error_frame or m.is_fd)
    assert plain.counts() == frames.counts()
    assert plain.stop(2.0).data == frames.stop(2.0).data
