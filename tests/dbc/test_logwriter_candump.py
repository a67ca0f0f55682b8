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


def _in_chunks(path: Path, frames: list[can.Message], size: int) -> bytes:
    writer = CandumpWriter(path)
    for at in range(0, len(frames), size):
        writer.on_messages(frames[at : at + size])
    writer.on_messages([])
    writer.stop()
    return path.read_bytes()


@pytest.mark.parametrize("size", [1, 3, len(KINDS)])
def test_messages_written_together_are_written_as_python_can_writes_them(tmp_path: Path, size: int) -> None:
    assert _in_chunks(tmp_path / "b.log", KINDS, size) == _python_can(tmp_path / "p.log", KINDS)


@settings(max_examples=100)
@given(frames=_frames, size=st.integers(1, 8))
def test_any_messages_written_together_are_written_as_python_can_writes_them(
    tmp_path_factory: pytest.TempPathFactory, frames: list[can.Message], size: int
) -> None:
    tmp = tmp_path_factory.mktemp("w")
    assert _in_chunks(tmp / "b.log", frames, size) == _python_can(tmp / "p.log", frames)


def _tick_frames(k: int) -> list[tuple[int, bytes]]:
    return [(0x200 + 0x41 * j, bytes((k + j + i) % 256 for i in range(j % 9))) for j in range(k % 6)]


def _frame_message(stamp: float, channel: str | None, frame: tuple[int, bytes], is_rx: bool) -> can.Message:
    frame_id, payload = frame
    return can.Message(stamp, frame_id, False, False, False, channel, len(payload), payload, False, is_rx)


@pytest.mark.parametrize("channel", [None, "can1", "7"])
@pytest.mark.parametrize("is_rx", [False, True])
def test_frames_are_written_as_python_can_writes_their_messages(
    tmp_path: Path, channel: str | None, is_rx: bool
) -> None:
    # Interleaved with messages; the first tick's stamp is below the first frame's, so
    # its frames are written at that floor, as python-can writes them.
    first = can.Message(timestamp=1.7e9 + 0.5, arbitration_id=0x123, is_extended_id=False, data=b"\x05")
    ticks = [(1.7e9 + 0.25 if k == 0 else 1.7e9 + 0.5 + k * 1e-3, _tick_frames(k)) for k in range(40)]
    expected = [first]
    writer = LogWriter(tmp_path / "b.log")
    writer.on_messages([first])
    for stamp, frames in ticks:
        writer.on_frames(stamp, channel, frames, is_rx=is_rx)
        writer.on_message_received(first)
        expected += [*(_frame_message(stamp, channel, f, is_rx) for f in frames), first]
    writer.stop()
    assert writer.frames == len(expected)
    assert (tmp_path / "b.log").read_bytes() == _python_can(tmp_path / "p.log", expected)


def test_frames_as_the_first_lines_set_the_floor(tmp_path: Path) -> None:
    writer = CandumpWriter(tmp_path / "b.log")
    writer.write_frames(3.0, None, [(0x10, b"\x01")], False)
    writer.write_frames(2.0, None, [(0x11, b"")], False)
    writer.stop()
    assert (tmp_path / "b.log").read_bytes() == b"(3.000000) vcan0 010#01 T\n(3.000000) vcan0 011# T\n"


@pytest.mark.parametrize("name", ["x.asc", "x.blf", "x.log.gz", "x.db"])
def test_frames_and_messages_go_to_other_formats_as_the_messages(tmp_path: Path, name: str) -> None:
    messages = [KINDS[0], KINDS[3], KINDS[9]]
    ticks = [(6.0 + k * 1e-3, _tick_frames(k)) for k in range(20)]
    with LogWriter(tmp_path / f"one-{name}") as one:
        for m in messages:
            one.on_message_received(m)
        for stamp, frames in ticks:
            for f in frames:
                one.on_message_received(_frame_message(stamp, "can2", f, False))
    with LogWriter(tmp_path / f"all-{name}") as together:
        together.on_messages(messages)
        for stamp, frames in ticks:
            together.on_frames(stamp, "can2", frames)
    assert together.frames == one.frames

    def read(path: Path) -> list[tuple[object, ...]]:
        with can.LogReader(str(path)) as reader:
            return [
                (m.timestamp, m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.is_fd, m.is_rx,
                 m.channel, m.dlc, bytes(m.data))
                for m in reader
            ]  # fmt: skip

    assert read(tmp_path / f"all-{name}") == read(tmp_path / f"one-{name}")
