"""Properties of the contract's codec and E2E CRC on arbitrary payloads and values (hypothesis).

cantools stays the reference: every payload :class:`clutch_gateway.dbc.codec.MessageCodec` decodes is
decoded by cantools too, and every CRC is cantools' ``compute_profile2_crc``. What may
go wrong on the encoding side (a value outside its DBC range, not finite, a signal missing)
is the documented ``ValueError``, never another exception and never a frame.
"""

from __future__ import annotations

import math

import cantools
import numpy as np
import pytest
from cantools.autosar.end_to_end import compute_profile2_crc
from hypothesis import given, settings
from hypothesis import strategies as st

from clutch_gateway.dbc import load_database
from clutch_gateway.dbc.codec import MessageCodec
from clutch_gateway.dbc.e2e import (
    COUNTER_MODULO,
    counter_of,
    crc_ok,
    data_id,
    profile2_crc,
    profile2_crc_block,
)

DB = load_database()
CODECS = {m.name: MessageCodec(m) for m in DB.messages}
NAMES = sorted(CODECS)

#: Every frame length a CAN controller can deliver: classic 0..8, CAN FD up to 64.
FRAME_LENGTHS = (*range(9), 12, 16, 20, 24, 32, 48, 64)


def _in_range(codec: MessageCodec) -> st.SearchStrategy[dict[str, float]]:
    """Values of every data signal inside its DBC range, edges included."""
    return st.fixed_dictionaries(
        {
            name: st.one_of(st.sampled_from([lo, hi]), st.floats(lo, hi))
            for name, (lo, hi) in codec.ranges().items()
        }
    )


def _bad_value(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.one_of(
        st.sampled_from([math.nan, math.inf, -math.inf]),
        st.floats(max_value=lo, exclude_max=True),
        st.floats(min_value=hi, exclude_min=True),
    )


def _cantools(name: str, payload: bytes) -> dict[str, float]:
    decoded = DB.get_message_by_name(name).decode(payload, decode_choices=False)
    return {k: float(v) for k, v in decoded.items()}


@settings(max_examples=150)
@given(name=st.sampled_from(NAMES), payload=st.binary(min_size=8, max_size=8))
def test_decode_one_matches_cantools_on_any_payload(name: str, payload: bytes) -> None:
    codec = CODECS[name]
    expected = _cantools(name, payload)
    got = dict(zip(codec.signal_names, codec.decode_one(payload), strict=True))
    assert got == pytest.approx({n: expected[n] for n in codec.signal_names}, rel=0.0, abs=1e-9)
    block = codec.decode(np.frombuffer(payload, dtype=np.uint8).reshape(1, 8))
    assert {n: float(v[0]) for n, v in block.items()} == pytest.approx(expected, rel=0.0, abs=1e-9)


@settings(max_examples=100)
@given(name=st.sampled_from([n for n in NAMES if n.startswith("RIG_")]),
       payload=st.binary(min_size=8, max_size=8))
def test_every_raw_rig_value_lies_inside_its_dbc_range(name: str, payload: bytes) -> None:
    # The gateway takes any value of an accepted frame as a measurement: the contract's rig
    # signals must span exactly their bits, so no payload decodes to a value outside the range.
    codec = CODECS[name]
    for sig, value in zip(codec.signal_names, codec.decode_one(payload), strict=True):
        lo, hi = codec.ranges()[sig]
        assert lo - 1e-9 <= value <= hi + 1e-9


@settings(max_examples=150)
@given(data=st.data(), name=st.sampled_from(NAMES), counter=st.integers(0, 10**6))
def test_encode_one_seals_what_cantools_decodes(data: st.DataObject, name: str, counter: int) -> None:
    codec = CODECS[name]
    values = data.draw(_in_range(codec))
    payload = codec.encode_one(values, counter)
    assert len(payload) == codec.length
    assert crc_ok(payload, codec.data_id)
    assert payload[0] == compute_profile2_crc(payload, codec.data_id)
    assert counter_of(payload) == counter % COUNTER_MODULO
    decoded = _cantools(name, payload)
    message = DB.get_message_by_name(name)
    for sig, v in values.items():
        half_step = message.get_signal_by_name(sig).scale / 2
        assert decoded[sig] == pytest.approx(v, rel=0.0, abs=half_step + 1e-9)
    block = codec.encode({k: np.array([v]) for k, v in values.items()}, np.array([counter]))
    assert bytes(block[0]) == payload


@settings(max_examples=150)
@given(data=st.data(), name=st.sampled_from(NAMES), counter=st.integers(0, 15))
def test_a_value_outside_its_range_or_not_finite_is_a_value_error(
    data: st.DataObject, name: str, counter: int
) -> None:
    codec = CODECS[name]
    values = data.draw(_in_range(codec))
    sig = data.draw(st.sampled_from(codec.signal_names))
    values[sig] = data.draw(_bad_value(*codec.ranges()[sig]))
    with pytest.raises(ValueError, match=sig):
        codec.encode_one(values, counter)
    with pytest.raises(ValueError, match=sig):
        codec.encode({k: np.array([v, 0.0 if k != sig else v]) for k, v in values.items()}, np.arange(2))


@settings(max_examples=60)
@given(data=st.data(), name=st.sampled_from(NAMES))
def test_a_missing_or_unknown_signal_is_a_value_error(data: st.DataObject, name: str) -> None:
    codec = CODECS[name]
    values = data.draw(_in_range(codec))
    if data.draw(st.booleans()):
        del values[data.draw(st.sampled_from(sorted(values)))]
    else:
        values[data.draw(st.text(min_size=1).filter(lambda s: s not in codec.signal_names))] = 0.0
    with pytest.raises(ValueError, match="expected signals"):
        codec.encode_one(values, 0)


@settings(max_examples=60)
@given(name=st.sampled_from(NAMES), rows=st.integers(0, 4), width=st.sampled_from(FRAME_LENGTHS),
       dims=st.sampled_from([1, 2, 3]))
def test_block_decode_of_a_wrong_shape_is_a_value_error(name: str, rows: int, width: int, dims: int) -> None:
    codec = CODECS[name]
    shape = {1: (width,), 2: (rows, width), 3: (rows, width, 1)}[dims]
    payloads = np.zeros(shape, dtype=np.uint8)
    if dims == 2 and width == codec.length:
        assert all(v.shape == (rows,) for v in codec.decode(payloads).values())
    else:
        with pytest.raises(ValueError, match="expected payloads of shape"):
            codec.decode(payloads)


@settings(max_examples=200)
@given(payload=st.binary(min_size=2, max_size=64), data_id_=st.integers(0, 255))
def test_profile2_crc_matches_cantools(payload: bytes, data_id_: int) -> None:
    assert profile2_crc(payload, data_id_) == compute_profile2_crc(payload, data_id_)


@settings(max_examples=60)
@given(width=st.integers(2, 8), data=st.data(), data_id_=st.integers(0, 255))
def test_block_crc_matches_the_single_frame_crc(width: int, data: st.DataObject, data_id_: int) -> None:
    rows = data.draw(st.lists(st.binary(min_size=width, max_size=width), min_size=1, max_size=8))
    block = np.frombuffer(b"".join(rows), dtype=np.uint8).reshape(len(rows), width)
    assert list(profile2_crc_block(block, data_id_)) == [profile2_crc(r, data_id_) for r in rows]


@settings(max_examples=200)
@given(payload=st.binary(max_size=64), data_id_=st.integers(0, 255))
def test_crc_ok_on_any_payload_is_cantools_check(payload: bytes, data_id_: int) -> None:
    expected = len(payload) >= 2 and compute_profile2_crc(payload, data_id_) == payload[0]
    assert crc_ok(payload, data_id_) is expected


@settings(max_examples=200)
@given(data=st.data(), name=st.sampled_from(NAMES), counter=st.integers(0, 15),
       length=st.integers(1, 8), pattern=st.integers(0, 255))
def test_every_error_burst_of_up_to_8_bits_fails_the_crc(
    data: st.DataObject, name: str, counter: int, length: int, pattern: int
) -> None:
    # CRC-8H2F detects every burst no longer than its degree. The CRC runs MSB first over
    # bytes 1..7, so a burst is contiguous in that order; a change confined to the CRC byte
    # itself is caught as well.
    codec = CODECS[name]
    sealed = codec.encode_one(data.draw(_in_range(codec)), counter)
    burst = (pattern & ((1 << length) - 1)) | 1 | (1 << (length - 1))
    if data.draw(st.booleans()):
        start = data.draw(st.integers(0, 56 - length))
        covered = int.from_bytes(sealed[1:], "big") ^ (burst << start)
        corrupted = sealed[:1] + covered.to_bytes(7, "big")
    else:
        corrupted = bytes([sealed[0] ^ (burst << data.draw(st.integers(0, 8 - length)))]) + sealed[1:]
    assert not crc_ok(corrupted, codec.data_id)


def test_every_message_has_a_data_id_inside_a_byte(db: cantools.database.can.Database) -> None:
    # The table CRC indexes with the data ID: one outside 0..255 would be an IndexError per frame.
    assert all(0 <= data_id(m) <= 255 for m in db.messages)
