"""The sealing transmitter: counter wrap, clamp-and-count, CRC as cantools and the receiver check it."""

from __future__ import annotations

import cantools
import numpy as np
import pytest
from cantools.autosar.end_to_end import check_profile2_crc, compute_profile2_crc

from clutch_gateway.dbc.codec import MessageCodec
from clutch_gateway.dbc.e2e import counter_of, data_id
from clutch_gateway.dbc.transmitter import Transmitter, _seal_in_range
from clutch_gateway.gateway.e2e import E2EReceiver, E2EStatus

ESTIMATE = "TCU_EstimateA"
PRESSURES = "RIG_PressuresA"


def _pressure(msg: cantools.database.can.Message, payload: bytes) -> float:
    """``ClutchPressure`` of ``payload`` as cantools, the reference, decodes it."""
    decoded = msg.decode(payload, decode_choices=False)
    assert isinstance(decoded, dict)
    value = decoded["ClutchPressure"]
    assert isinstance(value, int | float)
    return float(value)


def _mid(tx: Transmitter) -> dict[str, float]:
    return {n: float(round((lo + hi) / 2)) for n, (lo, hi) in tx.ranges.items()}


def test_the_counter_runs_on_and_wraps_after_15(db: cantools.database.can.Database) -> None:
    tx = Transmitter(db.get_message_by_name(ESTIMATE))
    counters = [counter_of(tx.pack(_mid(tx))) for _ in range(35)]
    assert counters == [k % 16 for k in range(35)]
    # A block continues the same counter, and a frame after it continues the block.
    block = tx.pack_block({n: np.full(20, v) for n, v in _mid(tx).items()})
    assert [counter_of(p) for p in block] == [k % 16 for k in range(35, 55)]
    assert counter_of(tx.pack(_mid(tx))) == 55 % 16 and tx.counter == 56 % 16


def test_every_frame_is_sealed_as_cantools_and_the_gateways_receiver_check_it(
    db: cantools.database.can.Database,
) -> None:
    msg = db.get_message_by_name(PRESSURES)
    tx = Transmitter(msg)
    did = data_id(msg)
    rng = np.random.default_rng(3)
    receiver = E2EReceiver(did)
    statuses = []
    for _ in range(40):
        values = {n: float(rng.uniform(lo, hi)) for n, (lo, hi) in tx.ranges.items()}
        payload = tx.pack(values)
        assert payload[0] == compute_profile2_crc(payload, did)
        assert check_profile2_crc(payload, did)
        statuses.append(receiver.check(payload))
    block = tx.pack_block({n: rng.uniform(lo, hi, 40) for n, (lo, hi) in tx.ranges.items()})
    for p in block:
        assert check_profile2_crc(bytes(p), did)
        statuses.append(receiver.check(bytes(p)))
    assert statuses == [E2EStatus.INITIAL] + [E2EStatus.OK] * 79


def test_values_outside_the_range_are_clamped_and_counted(db: cantools.database.can.Database) -> None:
    msg = db.get_message_by_name(ESTIMATE)
    tx = Transmitter(msg)
    lo, hi = tx.ranges["ClutchPressure"]
    values = _mid(tx)
    for v, want in ((hi + 1.0, hi), (lo - 1.0, lo), (hi, hi), (lo, lo)):
        assert _pressure(msg, tx.pack({**values, "ClutchPressure": v})) == pytest.approx(want)
    assert tx.clamped == 2
    block = {n: np.full(5, v) for n, v in values.items()}
    block["ClutchPressure"] = np.array([lo - 1.0, lo, hi, hi + 0.5, hi + 9.0])
    payloads = tx.pack_block(block)
    assert tx.clamped == 5
    got = np.array([_pressure(msg, bytes(p)) for p in payloads])
    np.testing.assert_allclose(got, np.array([lo, lo, hi, hi, hi]), atol=1e-9)


def test_nan_is_refused_not_clamped(db: cantools.database.can.Database) -> None:
    tx = Transmitter(db.get_message_by_name(ESTIMATE))
    with pytest.raises(ValueError, match="outside"):
        tx.pack({**_mid(tx), "ClutchPressure": float("nan")})
    with pytest.raises(ValueError, match="expected signals"):
        tx.pack({**_mid(tx), "Bogus": 1.0})
    assert tx.clamped == 0


def test_a_frame_is_byte_identical_to_the_codecs_and_to_a_block_row(
    db: cantools.database.can.Database,
) -> None:
    rng = np.random.default_rng(11)
    for name in ("TCU_EstimateA", "TCU_GatewayStatus", "TCU_GatewayHealth", "RIG_Speeds", "RIG_Solenoid"):
        msg = db.get_message_by_name(name)
        one, block, codec = Transmitter(msg), Transmitter(msg), MessageCodec(msg)
        rows = []
        for i in range(40):
            vals = {}
            for sig, (lo, hi) in one.ranges.items():
                scale = float(msg.get_signal_by_name(sig).scale)
                v = [lo, hi, lo + scale][i] if i < 3 else float(lo + rng.uniform(0, 1) * (hi - lo))
                vals[sig] = float(round(v)) if scale == 1 else v
            rows.append(vals)
            assert one.pack(vals) == codec.encode_one(vals, i % 16), (name, vals)
        payloads = block.pack_block({s: np.array([r[s] for r in rows]) for s in block.ranges})
        assert [bytes(p) for p in payloads] == [codec.encode_one(r, i % 16) for i, r in enumerate(rows)]


def test_reseal_sets_the_counter_and_a_valid_crc_leaving_the_data(db: cantools.database.can.Database) -> None:
    msg = db.get_message_by_name(PRESSURES)
    tx = Transmitter(msg)
    did = data_id(msg)
    frames = [tx.pack(_mid(tx)) for _ in range(3)]
    # The sender's counter is stuck: frame 2 goes out with frame 1's counter.
    stuck = tx.reseal(frames[2], counter_of(frames[1]))
    assert counter_of(stuck) == counter_of(frames[1]) and check_profile2_crc(bytes(stuck), did)
    assert stuck[2:] == frames[2][2:] and stuck[1] & 0xF0 == frames[2][1] & 0xF0
    receiver = E2EReceiver(did)
    assert [receiver.check(f) for f in (frames[0], frames[1], stuck)] == [
        E2EStatus.INITIAL,
        E2EStatus.OK,
        E2EStatus.REPEATED,
    ]
    # Counters are taken modulo 16.
    assert counter_of(tx.reseal(frames[0], 16 + 5)) == 5


def test_pack_values_is_pack_in_signal_order(db: cantools.database.can.Database) -> None:
    # Two transmitters of one message in lockstep, one fed mappings and one the values in
    # signal order, some outside their range: the same frames, counters and clamp counts.
    rng = np.random.default_rng(17)
    for msg in db.messages:
        by_name, in_order = Transmitter(msg), Transmitter(msg)
        assert in_order.signal_names == MessageCodec(msg).signal_names
        for _ in range(40):
            row = {}
            for sig, (lo, hi) in by_name.ranges.items():
                v = float(rng.uniform(lo - 0.2 * (hi - lo), hi + 0.2 * (hi - lo)))
                row[sig] = float(round(v)) if msg.get_signal_by_name(sig).scale == 1 else v
            assert in_order.pack_values([row[s] for s in in_order.signal_names]) == by_name.pack(row)
        assert in_order.clamped == by_name.clamped > 0
        assert in_order.counter == by_name.counter


def test_pack_values_refuses_a_wrong_count_and_nan_without_counting_on(
    db: cantools.database.can.Database,
) -> None:
    tx = Transmitter(db.get_message_by_name(ESTIMATE))
    with pytest.raises(ValueError, match="expected 4 values"):
        tx.pack_values([0.5, 0.01, 3])
    with pytest.raises(ValueError, match="ClutchPressure: nan outside"):
        tx.pack_values([float("nan"), 0.01, 3, 1])
    assert (tx.counter, tx.clamped) == (0, 0)


def test_pack_values_rounds_half_steps_as_the_codec_does(db: cantools.database.can.Database) -> None:
    # The compiled in-range path against the codec's Python arithmetic, on every message:
    # values half way between two raw steps (where a rounding rule shows), then random ones.
    rng = np.random.default_rng(23)
    for msg in db.messages:
        tx, codec = Transmitter(msg), MessageCodec(msg)
        for i in range(60):
            values = []
            for _, _, scale, offset in codec.layout:
                lo, hi = tx.ranges[codec.signal_names[len(values)]]
                steps = int((hi - lo) / scale)
                if i < 20 and steps >= 2:
                    k = round((lo - offset) / scale) + int(rng.integers(0, steps - 1))
                    v = offset + (k + 0.5) * scale
                else:
                    v = float(rng.uniform(lo, hi))
                values.append(min(max(v, lo), hi))
            counter = tx.counter
            assert tx.pack_values(values) == codec.encode_values(values, counter), (msg.name, values)
        assert tx.clamped == 0


def test_every_message_seals_through_one_compiled_specialisation(db: cantools.database.can.Database) -> None:
    # Start-up: numba's cache loads each specialisation on its own, so messages of two to
    # five signals must not each make one. Every message's in-range frame, once.
    sealed = 0
    for msg in db.messages:
        tx = Transmitter(msg)
        if tx._compiled:
            tx.pack_values([lo for lo, _ in (tx.ranges[n] for n in tx.signal_names)])
            sealed += 1
    assert sealed > 1
    assert len({len(sig[1]) for sig in _seal_in_range.signatures}) == 1
