"""The block writer of candump logs writes python-can's bytes, frame for frame, block boundaries included."""

from __future__ import annotations

from pathlib import Path

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from clutch_gateway.dbc import candump, logwriter
from clutch_gateway.dbc.candump import CandumpWriter
from clutch_gateway.dbc.frame_block import SLOT_BYTES, FrameBlock
from clutch_gateway.dbc.logwriter import LogWriter


def _python_can(path: Path, frames: list[can.Message]) -> bytes:
    with can.CanutilsLogWriter(str(path)) as writer:
        for m in frames:
            writer.on_message_received(m)
    return path.read_bytes()


def _blocks(path: Path, frames: list[can.Message]) -> bytes:
    writer = CandumpWriter(path)
    for m in frames:
        writer.on_message_received(m)
    writer.stop()
    return path.read_bytes()


#: Frames of every kind, with python-can's timestamp and channel rules exercised: the
#: first timestamp is the floor (an earlier or missing one is written at it), a channel
#: of digits becomes can<N>, none becomes vcan0.
KINDS = [
    can.Message(
        timestamp=5.25, arbitration_id=0x100, is_extended_id=False, data=b"\x01\x02", channel="vcan0"
    ),
    can.Message(timestamp=5.0, arbitration_id=0x7FF, is_extended_id=False, data=b"", channel=0, is_rx=False),
    can.Message(timestamp=None, arbitration_id=0x1ABCDEF0, data=b"\xff" * 8, channel="1"),  # type: ignore[arg-type]
    can.Message(timestamp=6.0, arbitration_id=0x123, is_extended_id=False, is_remote_frame=True, dlc=4),
    can.Message(timestamp=6.1, arbitration_id=0x12345678, is_remote_frame=True, dlc=8, is_rx=False),
    can.Message(timestamp=6.2, is_error_frame=True, channel="can1"),
    can.Message(timestamp=6.3, is_error_frame=True, is_remote_frame=True),
    can.Message(timestamp=6.4, is_error_frame=True, is_fd=True, data=b"\x01"),
    can.Message(timestamp=6.5, arbitration_id=0x123, is_extended_id=False, is_fd=True, data=bytes(range(64))),
    can.Message(timestamp=6.6, arbitration_id=0x123, is_fd=True, bitrate_switch=True, data=b"\xaa" * 12),
    can.Message(timestamp=6.7, arbitration_id=0x1, is_fd=True, error_state_indicator=True, is_rx=False),
    can.Message(
        timestamp=6.8,
        arbitration_id=0x1,
        is_fd=True,
        bitrate_switch=True,
        error_state_indicator=True,
        data=b"\x00",
    ),
    can.Message(timestamp=1.7e9 + 0.123456, arbitration_id=0x100, is_extended_id=False, channel="can-x (1)"),
    can.Message(timestamp=0.0, arbitration_id=0xFFF, is_extended_id=False, channel=3, data=b"\x10"),
]


def test_every_kind_of_frame_is_written_as_python_can_writes_it(tmp_path: Path) -> None:
    assert _blocks(tmp_path / "b.log", KINDS) == _python_can(tmp_path / "p.log", KINDS)


def test_a_first_frame_without_timestamp_sets_the_floor_at_zero(tmp_path: Path) -> None:
    frames = [can.Message(timestamp=None, arbitration_id=1), *KINDS]  # type: ignore[arg-type]
    written = _blocks(tmp_path / "b.log", frames)
    assert written == _python_can(tmp_path / "p.log", frames)
    assert written.startswith(b"(0.000000) vcan0 00000001# R\n")


def test_blocks_are_written_whole_and_in_order(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(candump, "BLOCK_LINES", 3)
    frames = [
        can.Message(
            timestamp=k * 1e-3, arbitration_id=0x100 + k % 7, is_extended_id=False, data=bytes([k % 256])
        )
        for k in range(100)
    ]
    assert _blocks(tmp_path / "b.log", frames) == _python_can(tmp_path / "p.log", frames)


def test_log_writer_writes_candump_logs_through_the_block_writer_and_verifies_them(tmp_path: Path) -> None:
    with LogWriter(tmp_path / "out.log") as writer:
        for m in KINDS:
            writer.on_message_received(m)
    assert writer.frames == len(KINDS)
    assert (tmp_path / "out.log").read_bytes() == _python_can(tmp_path / "p.log", KINDS)


_frames = st.lists(
    st.builds(
        can.Message,
        timestamp=st.one_of(st.none(), st.floats(0, 2e9, allow_nan=False)),
        arbitration_id=st.integers(0, 0x1FFFFFFF),
        is_extended_id=st.booleans(),
        is_remote_frame=st.booleans(),
        is_error_frame=st.booleans(),
        channel=st.one_of(st.none(), st.integers(0, 99), st.sampled_from(["can0", "7", "vcan1", "x y"])),
        data=st.binary(max_size=64),
        is_fd=st.booleans(),
        is_rx=st.booleans(),
        bitrate_switch=st.booleans(),
        error_state_indicator=st.booleans(),
    ),
    max_size=40,
)


@settings(max_examples=200)
@given(frames=_frames)
def test_any_frames_are_written_as_python_can_writes_them(
    tmp_path_factory: pytest.TempPathFactory, frames: list[can.Message]
) -> None:
    tmp = tmp_path_factory.mktemp("w")
    assert _blocks(tmp / "b.log", frames) == _python_can(tmp / "p.log", frames)


@pytest.mark.parametrize("chunk", [1, 2, 3, 7, 1 << 20])
@pytest.mark.parametrize("eol", ["\n", "\r\n", "\r"])
def test_candump_records_are_counted_on_the_bytes_as_the_text_count_does(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, chunk: int, eol: str
) -> None:
    monkeypatch.setattr(logwriter, "_COUNT_CHUNK", chunk)
    lines = [
        "(1.0) can0 100#00 R",
        "",
        "  ",
        " (2.0) can0 100#00 R",
        "(3.0) can0 100#(( R",
        "((",
        "x(",
        "(4.0)",
    ]
    path = tmp_path / "in.log"
    path.write_bytes(eol.join(lines).encode())
    counted = logwriter._candump_records(path)
    assert counted == logwriter._text_records(path, ".log", compressed=False) == 4


def _block(stamps: list[float], channel: str = "vcan0") -> FrameBlock:
    n = len(stamps)
    ids = [(0x100 + 0x37 * k) % 0x800 for k in range(n)]
    lengths = [k % 9 for k in range(n)]
    data = bytes((k * 13 + j) % 256 for k in range(n) for j in range(SLOT_BYTES))
    return FrameBlock(channel, stamps, ids, lengths, data)


@pytest.mark.parametrize("channel", ["vcan0", "0", "can-x (1)"])
def test_a_block_of_frames_is_written_as_python_can_writes_its_messages(tmp_path: Path, channel: str) -> None:
    # Two blocks and a message between them; the second block's first frame is stamped before
    # the first frame of all, so it is written at that floor, as python-can writes it.
    first = _block([1.5 + 1e-4 * k for k in range(40)], channel)
    second = _block([1.0, *(2.0 + 1e-4 * k for k in range(1, 30))], channel)
    middle = can.Message(timestamp=1.9, arbitration_id=0x7FF, is_extended_id=False, data=b"\x01",
                         channel=channel)
    expected = _python_can(tmp_path / "p.log", [*first.messages(), middle, *second.messages()])
    writer = LogWriter(tmp_path / "b.log")
    writer.on_block(first)
    writer.on_message_received(middle)
    writer.on_block(second)
    writer.on_block(_block([]))
    writer.stop()
    assert writer.frames == 71
    assert (tmp_path / "b.log").read_bytes() == expected


def test_a_block_goes_to_other_formats_as_its_messages(tmp_path: Path) -> None:
    block = _block([0.5 + 1e-3 * k for k in range(25)])
    with LogWriter(tmp_path / "b.asc") as writer:
        writer.on_block(block)
    with can.LogReader(str(tmp_path / "b.asc")) as reader:
        read = list(reader)
    assert [(m.arbitration_id, bytes(m.data)) for m in read] == [
        (m.arbitration_id, bytes(m.data)) for m in block.messages()
    ]
    assert writer.frames == 25
