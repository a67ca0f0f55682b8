"""Input validity like a TCU: E2E gates every update, leaky counter score, timeouts, SI units."""

from __future__ import annotations

import math

import can
import cantools
import numpy as np
import pytest

from clutch_gateway.dbc.e2e import data_id, profile2_crc
from clutch_gateway.gateway.estimators.base import InputState
from clutch_gateway.gateway.inputs import RIG_INPUTS, FrameKind, InputMonitor, clutch_sources

from .conftest import RigFrames, corrupted


def _monitor(db: cantools.database.can.Database, timeout_periods: int = 5, max_bad: int = 5) -> InputMonitor:
    return InputMonitor(db, timeout_periods=timeout_periods, max_bad_counters=max_bad)


def test_decoder_matches_cantools_on_every_rig_message(db: cantools.database.can.Database) -> None:
    # Bit for bit: cantools' value times the unit factor, the same two roundings, of what
    # on_frame takes in from a sealed frame of random data.
    rng = np.random.default_rng(7)
    randoms = (rng.integers(0, 256, 8, dtype=np.uint8).tobytes() for _ in range(300))
    payloads = [bytes(8), b"\xff" * 8, *randoms]
    mon = _monitor(db)
    for name, factors in RIG_INPUTS.items():
        msg = db.get_message_by_name(name)
        st = mon.messages[name]
        assert set(st.unpacker.names) == set(factors)
        for raw in payloads:
            payload = bytearray(raw)
            payload[0] = profile2_crc(payload, data_id(msg))
            st.receiver.last_counter = None  # each frame the first: accepted whatever its counter
            frame = can.Message(arbitration_id=msg.frame_id, is_extended_id=False, data=payload)
            assert mon.on_frame(frame, 0.0) is FrameKind.ACCEPTED
            ref = msg.decode(bytes(payload), decode_choices=False)
            assert st.values == [ref[s] * factors[s] for s in st.unpacker.names], payload.hex()


def test_a_frame_at_the_time_of_a_hold_is_seen_by_the_next_one(
    db: cantools.database.can.Database, rig: RigFrames
) -> None:
    # The live loop and the replay can take a frame stamped at the tick's own time after
    # the tick asked for the inputs: the next ask at that time must see it.
    mon = _monitor(db, max_bad=1)
    for msg in rig.tick(0, 1.0):
        mon.on_frame(msg, msg.timestamp)
    now = 1.0005
    assert mon.clutch_inputs("B", now).ps4.value == pytest.approx(0.35e6, abs=1.0)
    mon.on_frame(rig.frame("RIG_PressuresB", now, {"PS4": 0.9}), now)
    held = mon.clutch_inputs("B", now)
    assert held.ps4.value == pytest.approx(0.9e6, abs=1.0) and held.ps4.age == 0.0
    # A rejected frame changes no value, but this one puts the speeds' counter score at its limit.
    assert mon.clutch_inputs("A", now).engine_speed.state is InputState.OK
    assert mon.on_frame(rig.frame("RIG_Speeds", now, counter=0), now) is FrameKind.REJECTED
    for clutch in ("A", "B"):
        assert mon.clutch_inputs(clutch, now).engine_speed.state is InputState.STALE


@pytest.mark.parametrize("silence", [0, 3, 12, 30])
def test_the_held_inputs_are_each_sources_measurement(
    db: cantools.database.can.Database, rig: RigFrames, silence: int
) -> None:
    # Frames for 20 ticks, then none for `silence` ticks but the solenoid's: every input of
    # both clutches, at every tick, is what measurement() says of its own source.
    mon = _monitor(db, timeout_periods=2)
    for k in range(20 + silence):
        t = 1.0 + k * 1e-3
        frames = rig.tick(k, t) if k < 20 else [rig.frame("RIG_Solenoid", t + 5e-5)]
        for msg in frames:
            mon.on_frame(msg, msg.timestamp)
        now = t + 5e-4
        mon.poll(now)
        for clutch in ("A", "B"):
            held = mon.clutch_inputs(clutch, now).measurements()
            for m, (message, signal) in zip(held, clutch_sources(clutch), strict=True):
                want = mon.measurement(message, signal, now)
                assert (m.state, m.age) == (want.state, want.age), (k, message, signal)
                assert m.value == want.value or (math.isnan(m.value) and math.isnan(want.value))


@pytest.mark.parametrize("silence", [0, 3, 12, 30])
def test_the_value_reader_gives_each_measurements_value(
    db: cantools.database.can.Database, rig: RigFrames, silence: int
) -> None:
    # What a replay records of every tick: through OK, stale and invalid (never seen,
    # then silent), and a counter score at its limit, the values measurement() gives.
    mon = _monitor(db, timeout_periods=2, max_bad=1)
    signals = [(m, s) for m in RIG_INPUTS for s in RIG_INPUTS[m]]
    read = mon.value_reader(signals)
    assert all(math.isnan(v) for v in read(0.5))
    for k in range(20 + silence):
        t = 1.0 + k * 1e-3
        frames = rig.tick(k, t) if k < 20 else [rig.frame("RIG_Solenoid", t + 5e-5)]
        if k == 10:
            frames.append(rig.frame("RIG_Speeds", t + 4e-4, counter=0))
        for msg in frames:
            mon.on_frame(msg, msg.timestamp)
        now = t + 5e-4
        want = [mon.measurement(m, s, now).value for m, s in signals]
        got = read(now)
        assert len(got) == len(want)
        for g, w in zip(got, want, strict=True):
            assert g == w or (math.isnan(g) and math.isnan(w)), k


def test_values_are_held_in_si_units(db: cantools.database.can.Database, rig: RigFrames) -> None:
    mon = _monitor(db)
    for msg in rig.tick(0, 1.0):
        assert mon.on_frame(msg, msg.timestamp) is FrameKind.ACCEPTED
    ins = mon.clutch_inputs("A", 1.0005)
    assert ins.ps4.value == pytest.approx(0.8e6, abs=1.0)
    assert ins.current.value == pytest.approx(0.5, abs=1e-4)
    assert ins.turbine_speed.value == pytest.approx(1000.0 * 2 * math.pi / 60)
    assert ins.ps4.age == pytest.approx(1.0005 - rig.tick(0, 1.0)[1].timestamp)
    assert mon.measurement("RIG_PressuresA", "PS3", 1.0005).value == pytest.approx(0.7e6, abs=1.0)
    assert not hasattr(ins, "ps3")


def test_a_rejected_frame_never_changes_an_input(db: cantools.database.can.Database, rig: RigFrames) -> None:
    # The shape of opendbc's test_parser_no_partial_update: only a frame with good CRC
    # and counter updates the values.
    mon = _monitor(db)
    good = rig.frame("RIG_PressuresA", 1.000, {"PS4": 0.5})
    assert mon.on_frame(good, 1.000) is FrameKind.ACCEPTED
    before = mon.clutch_inputs("A", 1.0005).ps4
    bad_crc = corrupted(rig.frame("RIG_PressuresA", 1.001, {"PS4": 1.5}), byte=7)
    assert mon.on_frame(bad_crc, 1.001) is FrameKind.REJECTED
    repeated = rig.frame("RIG_PressuresA", 1.002, {"PS4": 1.5}, counter=0)
    assert mon.on_frame(repeated, 1.002) is FrameKind.REJECTED
    after = mon.measurement("RIG_PressuresA", "PS4", 1.0005)
    assert after.value == before.value == pytest.approx(0.5e6, abs=1.0)
    assert after.age == before.age
    counts = mon.counts()
    assert (counts.crc_errors, counts.counter_errors) == (1, 1)
    assert (
        mon.on_frame(rig.frame("RIG_PressuresA", 1.003, {"PS4": 1.5}, counter=1), 1.003) is FrameKind.ACCEPTED
    )
    assert mon.measurement("RIG_PressuresA", "PS4", 1.003).value == pytest.approx(1.5e6, abs=1.0)


@pytest.mark.parametrize("periods", [1, 5, 10])
def test_timeout_exactly_at_n_periods(
    db: cantools.database.can.Database, rig: RigFrames, periods: int
) -> None:
    mon = _monitor(db, timeout_periods=periods)
    t_last = 2.000123
    mon.on_frame(rig.frame("RIG_Speeds", t_last), t_last)
    for n in range(0, 3 * periods + 2):
        now = t_last + n * 0.010
        mon.poll(now)
        state = mon.measurement("RIG_Speeds", "EngineSpeed", now).state
        assert (state is not InputState.OK) == (n >= periods), n
        assert (state is InputState.INVALID) == (n >= 2 * periods), n
    assert mon.counts().timeouts == 1
    back = t_last + 4 * periods * 0.010
    mon.on_frame(rig.frame("RIG_Speeds", back), back)
    assert mon.measurement("RIG_Speeds", "EngineSpeed", back).state is InputState.OK
    mon.poll(back + periods * 0.010)
    assert mon.counts().timeouts == 2


def test_a_silence_between_polls_still_counts_one_timeout(
    db: cantools.database.can.Database, rig: RigFrames
) -> None:
    mon = _monitor(db)
    mon.on_frame(rig.frame("RIG_Solenoid", 1.0), 1.0)
    mon.on_frame(rig.frame("RIG_Solenoid", 1.0), 1.006)
    assert mon.counts().timeouts == 1


def test_invalid_until_first_seen(db: cantools.database.can.Database) -> None:
    m = _monitor(db).measurement("RIG_Solenoid", "CurrentB", 5.0)
    assert m.state is InputState.INVALID
    assert math.isnan(m.value) and math.isinf(m.age)


def test_leaky_counter_threshold_exactly(db: cantools.database.can.Database, rig: RigFrames) -> None:
    max_bad = 5
    mon = _monitor(db, max_bad=max_bad)
    t = 1.0
    mon.on_frame(rig.frame("RIG_Solenoid", t, counter=3), t)
    for n in range(1, max_bad + 1):
        t += 1e-4
        assert mon.on_frame(rig.frame("RIG_Solenoid", t, counter=3), t) is FrameKind.REJECTED
        state = mon.measurement("RIG_Solenoid", "CurrentA", t).state
        assert (state is InputState.OK) == (n < max_bad), n
    t += 1e-4
    mon.on_frame(rig.frame("RIG_Solenoid", t, counter=3), t)
    assert mon.messages["RIG_Solenoid"].counter_score == max_bad
    t += 1e-4
    assert mon.on_frame(rig.frame("RIG_Solenoid", t, counter=4), t) is FrameKind.ACCEPTED
    assert mon.measurement("RIG_Solenoid", "CurrentA", t).state is InputState.OK


def test_alternating_faults_leak_away(db: cantools.database.can.Database, rig: RigFrames) -> None:
    mon = _monitor(db, max_bad=2)
    t = 1.0
    counter = 0
    for _ in range(20):
        mon.on_frame(rig.frame("RIG_Solenoid", t, counter=counter), t)
        mon.on_frame(rig.frame("RIG_Solenoid", t, counter=counter), t)
        counter = (counter + 1) % 16
        assert mon.measurement("RIG_Solenoid", "CurrentA", t).state is InputState.OK
        t += 1e-3
    assert mon.counts().counter_errors == 20


def test_frames_that_are_not_rig_inputs_are_counted(
    db: cantools.database.can.Database, rig: RigFrames
) -> None:
    mon = _monitor(db)
    tcu = db.get_message_by_name("TCU_EstimateA").frame_id
    frames = [
        (can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(8)), FrameKind.UNKNOWN),
        (can.Message(arbitration_id=0x100, is_extended_id=True, data=bytes(8)), FrameKind.UNKNOWN),
        (can.Message(is_error_frame=True), FrameKind.ERROR),
        (can.Message(arbitration_id=0x100, is_extended_id=False, is_remote_frame=True), FrameKind.REMOTE),
        (can.Message(arbitration_id=0x100, is_extended_id=False, is_fd=True, data=bytes(12)), FrameKind.FD),
        (can.Message(arbitration_id=tcu, is_extended_id=False, data=bytes(8)), FrameKind.IGNORED),
        (can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(3)), FrameKind.REJECTED),
    ]
    assert [mon.on_frame(m, 1.0) for m, _ in frames] == [k for _, k in frames]
    c = mon.counts()
    assert (c.unknown, c.error_frames, c.remote_frames, c.fd_frames, c.ignored, c.malformed) == (
        2,
        1,
        1,
        1,
        1,
        1,
    )
    assert mon.messages["RIG_Solenoid"].last_accepted is None


def _faulty_stream(rig: RigFrames, rng: np.random.Generator, ticks: int) -> list[can.Message]:
    """Rig frames of random values, one in five made faulty: every way a frame can fail or not belong."""
    ranges = {"CurrentA": 1.5, "CurrentB": 1.5, "EngineSpeed": 6000.0, "TurbineSpeed": 6000.0}
    ranges |= {"OutputSpeed": 4000.0} | {f"PS{k}": 2.0 for k in range(1, 5)}
    out: list[can.Message] = []
    for n in range(ticks):
        t = n * 1e-3
        names = [m for m in ("RIG_Solenoid", "RIG_PressuresA", "RIG_PressuresB", "RIG_Speeds")
                 if m != "RIG_Speeds" or n % 10 == 0]  # fmt: skip
        for name in names:
            codec = rig.codecs[name]
            values = {s: float(rng.uniform(0.0, ranges[s])) for s in codec.signal_names}
            counter = int(rng.integers(16)) if rng.random() < 0.05 else None
            msg = rig.frame(name, t, values, counter=counter)
            fault = rng.integers(12) if rng.random() < 0.2 else None
            if fault == 0:
                msg = corrupted(msg, byte=int(rng.integers(1, len(msg.data))))
            elif fault == 1:
                msg.data = msg.data[:-1]
                msg.dlc = len(msg.data)
            elif fault == 2:
                msg.is_extended_id = True
            elif fault == 3:
                msg = can.Message(timestamp=t, arbitration_id=msg.arbitration_id, is_extended_id=False,
                                  is_remote_frame=True, dlc=8)  # fmt: skip
            elif fault == 4:
                msg = can.Message(timestamp=t, is_error_frame=True)
            elif fault == 5:
                msg = can.Message(timestamp=t, arbitration_id=0x7FF, is_extended_id=False, data=bytes(8))
            out.append(msg)
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_prechecked_frames_leave_the_state_on_frame_alone_leaves(
    db: cantools.database.can.Database, seed: int
) -> None:
    # A replay's precheck computes the CRCs and values of a chunk ahead; fed with them,
    # the monitor must go through exactly the states it goes through alone: the same
    # verdict for every frame, and the same values, to the bit, and counts after each chunk.
    msgs = _faulty_stream(RigFrames(db), np.random.default_rng(seed), 600)
    alone, ahead = _monitor(db, max_bad=3), _monitor(db, max_bad=3)
    chunk = 97  # not a divisor of anything here: chunks end anywhere in a tick
    for start in range(0, len(msgs), chunk):
        part = msgs[start : start + chunk]
        checks = ahead.precheck(part)
        for msg, checked in zip(part, checks, strict=True):
            assert ahead.on_frame(msg, msg.timestamp, checked) is alone.on_frame(msg, msg.timestamp)
            for name, st in alone.messages.items():
                other = ahead.messages[name]
                assert np.array_equal(np.array(st.values), np.array(other.values), equal_nan=True)
                assert (st.last_accepted, st.counter_score, st.receiver.last_counter) == (
                    other.last_accepted, other.counter_score, other.receiver.last_counter)  # fmt: skip
        assert ahead.counts() == alone.counts()
    counts = alone.counts()
    # The stream did exercise every check.
    assert min(counts.crc_errors, counts.counter_errors, counts.malformed, counts.unknown) > 0
    assert min(counts.remote_frames, counts.error_frames) > 0
    assert sum(1 for c in checks if c is not None) > 0
