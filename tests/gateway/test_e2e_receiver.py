"""Receiver-side E2E checks: CRC first, then the counter step."""

from __future__ import annotations

import cantools

from clutch_gateway.dbc.codec import MessageCodec
from clutch_gateway.gateway.e2e import E2EReceiver, E2EStatus


def _frames(db: cantools.database.can.Database, counters: list[int]) -> list[bytes]:
    codec = MessageCodec(db.get_message_by_name("RIG_Speeds"))
    values = {"EngineSpeed": 800.0, "TurbineSpeed": 0.0, "OutputSpeed": 0.0}
    return [codec.encode_one(values, c) for c in counters]


def test_sequence_statuses(db: cantools.database.can.Database) -> None:
    codec = MessageCodec(db.get_message_by_name("RIG_Speeds"))
    rx = E2EReceiver(codec.data_id)
    frames = _frames(db, [14, 15, 0, 0, 3, 4])
    got = [rx.check(f) for f in frames]
    assert got == [E2EStatus.INITIAL, E2EStatus.OK, E2EStatus.OK, E2EStatus.REPEATED,
                   E2EStatus.WRONG_SEQUENCE, E2EStatus.OK]


def test_bad_crc_changes_no_state(db: cantools.database.can.Database) -> None:
    codec = MessageCodec(db.get_message_by_name("RIG_Speeds"))
    rx = E2EReceiver(codec.data_id)
    good = _frames(db, [5, 6])
    assert rx.check(good[0]) is E2EStatus.INITIAL
    bad = bytes([good[1][0] ^ 0xFF]) + good[1][1:]
    assert rx.check(bad) is E2EStatus.WRONG_CRC
    assert rx.check(good[1]) is E2EStatus.OK


def test_another_messages_data_id_fails_the_crc(db: cantools.database.can.Database) -> None:
    frame = _frames(db, [1])[0]
    other = MessageCodec(db.get_message_by_name("RIG_Solenoid")).data_id
    assert E2EReceiver(other).check(frame) is E2EStatus.WRONG_CRC


def test_lost_frames_within_max_delta_are_accepted(db: cantools.database.can.Database) -> None:
    codec = MessageCodec(db.get_message_by_name("RIG_Speeds"))
    rx = E2EReceiver(codec.data_id, max_delta_counter=3)
    frames = _frames(db, [1, 4, 9])
    assert [rx.check(f) for f in frames] == [E2EStatus.INITIAL, E2EStatus.OK_SOME_LOST,
                                             E2EStatus.WRONG_SEQUENCE]
