"""The block codec and table CRC agree with cantools, the reference, on every message."""

from __future__ import annotations

import cantools
import numpy as np
import pytest
from cantools.autosar.end_to_end import compute_profile2_crc

from clutch_gateway.dbc.codec import MessageCodec
from clutch_gateway.dbc.e2e import profile2_crc, profile2_crc_block


def _random_values(codec: MessageCodec, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    out = {}
    for name, (lo, hi) in codec.ranges().items():
        v = rng.uniform(lo, hi, n)
        v[:2] = (lo, hi)  # both ends of the range
        out[name] = v
    return out


@pytest.mark.parametrize(
    "name",
    [
        "RIG_Solenoid",
        "RIG_PressuresA",
        "RIG_PressuresB",
        "RIG_Speeds",
        "TCU_EstimateA",
        "TCU_EstimateB",
        "TCU_GatewayStatus",
    ],
)
def test_block_encode_matches_cantools_strict(db: cantools.database.can.Database, name: str) -> None:
    msg = db.get_message_by_name(name)
    codec = MessageCodec(msg)
    rng = np.random.default_rng(42)
    values = _random_values(codec, 300, rng)
    # Integer signals (choices, counts) take integer values.
    for sig in codec.signal_names:
        if msg.get_signal_by_name(sig).scale == 1:
            values[sig] = np.round(values[sig])
    counters = rng.integers(0, 1000, 300)
    block = codec.encode(values, counters)
    for i in range(300):
        expected = bytearray(
            msg.encode(
                {**{k: float(v[i]) for k, v in values.items()}, "CRC": 0, "Counter": int(counters[i]) % 16},
                strict=True,
            )
        )
        expected[0] = compute_profile2_crc(bytes(expected), codec.data_id)
        assert block[i].tobytes() == bytes(expected), (name, i)


@pytest.mark.parametrize("name", ["RIG_PressuresA", "RIG_Speeds", "TCU_EstimateB"])
def test_block_decode_matches_cantools(db: cantools.database.can.Database, name: str) -> None:
    msg = db.get_message_by_name(name)
    codec = MessageCodec(msg)
    payloads = np.random.default_rng(7).integers(0, 256, (200, 8), dtype=np.uint8)
    decoded = codec.decode(payloads)
    for i in range(200):
        ref = msg.decode(payloads[i].tobytes(), decode_choices=False)
        for sig, value in ref.items():
            assert decoded[sig][i] == pytest.approx(value, abs=1e-9), (sig, i)


def test_table_crc_matches_cantools_profile2() -> None:
    rng = np.random.default_rng(3)
    payloads = rng.integers(0, 256, (500, 8), dtype=np.uint8)
    ids = rng.integers(0, 256, 500)
    block = [int(profile2_crc_block(payloads[i : i + 1], int(ids[i]))[0]) for i in range(500)]
    for i in range(500):
        ref = compute_profile2_crc(payloads[i].tobytes(), int(ids[i]))
        assert profile2_crc(payloads[i].tobytes(), int(ids[i])) == ref == block[i]


def test_crc_check_value() -> None:
    # CRC-8H2F check value over "123456789" is 0xDF (AUTOSAR SWS CRC Library); here the
    # last byte plays the data ID and a dummy byte 0 is skipped.
    payload = b"\x00" + b"12345678"
    assert profile2_crc(payload, ord("9")) == 0xDF


def test_encode_refuses_missing_signals_and_non_finite(db: cantools.database.can.Database) -> None:
    codec = MessageCodec(db.get_message_by_name("RIG_Solenoid"))
    with pytest.raises(ValueError, match="expected signals"):
        codec.encode({"CurrentA": np.zeros(1)}, np.zeros(1))
    with pytest.raises(ValueError, match="outside"):
        codec.encode({"CurrentA": np.array([np.nan]), "CurrentB": np.zeros(1)}, np.zeros(1))


@pytest.mark.parametrize("name", ["RIG_PressuresA", "RIG_Speeds", "TCU_EstimateA", "TCU_GatewayStatus"])
def test_single_frame_paths_match_the_block_paths(db: cantools.database.can.Database, name: str) -> None:
    msg = db.get_message_by_name(name)
    codec = MessageCodec(msg)
    rng = np.random.default_rng(11)
    values = _random_values(codec, 100, rng)
    for sig in codec.signal_names:
        if msg.get_signal_by_name(sig).scale == 1:
            values[sig] = np.round(values[sig])
    counters = np.arange(100)
    block = codec.encode(values, counters)
    decoded = codec.decode(block)
    for i in range(100):
        one = codec.encode_one({k: float(v[i]) for k, v in values.items()}, i)
        assert one == block[i].tobytes()
        assert codec.decode_one(one) == pytest.approx([decoded[s][i] for s in codec.signal_names], abs=1e-12)


def test_decode_one_is_bit_exact_with_cantools_on_every_message(
    db: cantools.database.can.Database,
) -> None:
    # The precompiled layout is cantools' own arithmetic (raw * scale + offset): equal
    # floats, not close ones, on every message of the contract and any payload.
    rng = np.random.default_rng(5)
    randoms = (rng.integers(0, 256, 8, dtype=np.uint8).tobytes() for _ in range(300))
    payloads = [bytes(8), b"\xff" * 8, *randoms]
    for msg in db.messages:
        codec = MessageCodec(msg)
        for payload in payloads:
            ref = msg.decode(payload, decode_choices=False, scaling=True)
            want = [ref[s] for s in codec.signal_names]
            assert codec.decode_one(payload) == want, (msg.name, payload.hex())


def test_encode_values_is_encode_one_in_signal_order(db: cantools.database.can.Database) -> None:
    rng = np.random.default_rng(9)
    for msg in db.messages:
        codec = MessageCodec(msg)
        values = _random_values(codec, 50, rng)
        for sig in codec.signal_names:
            if msg.get_signal_by_name(sig).scale == 1:
                values[sig] = np.round(values[sig])
        for i in range(50):
            row = {k: float(v[i]) for k, v in values.items()}
            assert codec.encode_values([row[s] for s in codec.signal_names], i) == codec.encode_one(row, i)


def test_encode_values_refuses_a_wrong_count_and_values_outside_the_range(
    db: cantools.database.can.Database,
) -> None:
    codec = MessageCodec(db.get_message_by_name("TCU_EstimateA"))
    with pytest.raises(ValueError, match=r"TCU_EstimateA: expected 4 values \(ClutchPressure, .*got 3"):
        codec.encode_values([0.1, 0.0, 1], 0)
    for bad in (np.nan, np.inf, 6.5, -0.2):
        with pytest.raises(ValueError, match=r"TCU_EstimateA\.ClutchPressure: .* outside \[-0\.1, 6\.4535\]"):
            codec.encode_values([bad, 0.0, 1, 1], 0)
    with pytest.raises(ValueError, match=r"TCU_EstimateA\.Status: 4\.0 outside \[0, 3\]"):
        codec.encode_values([0.5, 0.0, 1, 4], 0)
