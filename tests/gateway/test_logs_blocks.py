"""The block reader of candump logs gives what python-can's reader gives, frame for frame, error for error.

The oracle is :class:`~clutch_gateway.gateway.logs.LogFrames` with ``blocks=False``:
python-can's :class:`can.CanutilsLogReader` fed line by line, as every candump log was
read before the block reader. Each file is read both ways, strict and with ``skip_bad``,
and the outcomes (every frame's fields and their types, log times, counts, or the
error's one line) must be the same.
"""

from __future__ import annotations

import io
from pathlib import Path

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from clutch_gateway.dbc.candump import CandumpWriter
from clutch_gateway.gateway import log_blocks
from clutch_gateway.gateway.errors import LogError
from clutch_gateway.gateway.log_blocks import PLAIN_LINE
from clutch_gateway.gateway.logs import LogFrames

from .conftest import RigFrames

FIELDS = (
    "timestamp",
    "arbitration_id",
    "is_extended_id",
    "is_remote_frame",
    "is_error_frame",
    "channel",
    "dlc",
    "data",
    "is_fd",
    "is_rx",
    "bitrate_switch",
    "error_state_indicator",
)

#: Records of every kind python-can reads that are plain (the block path)...
PLAIN_LINES = (
    "(1.000000) vcan0 100#0011223344556677 R\n",
    "(1.000001) can1 7FF# T\n",
    "(1.5) 0 123#AB r\n",
    "(2) 12 123#ab t\n",
    "(2.) vcan0 123#00\n",
    "(3.123456) can0 1ABCDEF0#0102 R\n",
    "(0.000000) can0 100#00 R\n",
    "(3.000000) can0 00000123#0102 T\n",
    "(3.000000) can0 123#R R\n",
    "(3.000000) can0 123#r5\n",
    "(3.000000) can0 12345678#R8 T\n",
    "(3.000000) can0 20000080#\n",
    "(3.000000) can0 20000080#0000000000000000\n",
    "(3.000000) can0 20000000#00 R\n",
    "(3.000000) can0 E0000123#00 R\n",
    "(3.000000) can0 123##0 R\n",
    "(3.000000) can0 123##1001122334455667788 R\n",
    "(3.000000) can0 1ABCDEF0##3" + "AA" * 64 + " T\n",
    "(3.000000) vcan0 123#" + "5A" * 64 + " R\n",
    "(3.000000) can-x_(1)# 123#00 R\n",
)
#: ... and that are not (python-can's path), blank lines included.
OTHER_LINES = (
    "  (4.000000)  can0  100#00  R  \n",
    "(4.000000) can0 100#00 R\r\n",
    "(4.000000) ٣ 123#00 R\n",
    "(4.000000) can0\u00a0123#00 R\n",
    "\n",
    "   \n",
)
GOOD_LINES = PLAIN_LINES + OTHER_LINES

#: Lines that are bad records (each raised or counted), and timestamps that are not times.
BAD_LINES = (
    "(5.000000) can0 100#0 R\n",
    "(5.000000) can0 1000#00 R\n",
    "(5.000000) can0 100#00 X\n",
    "5.000000 can0 100#00 R\n",
    "(5.000000) can0 100#zz R\n",
    "(5.000000) can0 ² 100#00 R\n",
    "(5.000000) can0 123#R² R\n",
    "(5.000000) ² 100#00 R\n",
    "(5.000000) can0 100#00 R (extra)\n",
    "(" + "9" * 400 + ") can0 100#00 R\n",
    "(99999.000000) can0 100#00 R\n",
    "(1700000000.123456) can0 100#00 R\n",
    "garbage\n",
    "(5.0\ufffd) can0 100#00 R\n",
    # python-can takes a direction only after a space.
    "(5.000000)\tcan0\t100#00\tR\n",
    # Hex FD flags, a hex remote DLC: python-can reads both as decimal and fails.
    "(5.000000) can0 123##A00 R\n",
    "(5.000000) can0 123#RA R\n",
    # A DLC above 64: no frame at all.
    "(5.000000) can0 100#" + "00" * 65 + " R\n",
)

Outcome = tuple[object, ...]


def _fields(msg: can.Message) -> tuple[object, ...]:
    values = tuple(getattr(msg, f) for f in FIELDS)
    return (*values, type(msg.channel), type(msg.data))


def _outcome(
    path: Path, *, blocks: bool, skip_bad: bool, channel: str | None, rig_ids: frozenset[int]
) -> Outcome:
    frames = LogFrames(path, skip_bad, channel=channel, rig_ids=rig_ids, blocks=blocks)
    try:
        got = [(t, _fields(m)) for t, m in frames.timed()]
    except LogError as err:
        return ("error", str(err), frames.bad_records)
    return (
        got,
        frames.bad_records,
        frames.truncated,
        frames.clock.out_of_order,
        frames.other_channels,
        frames.channels,
    )


def _same_both_ways(
    path: Path, channel: str | None = None, rig_ids: frozenset[int] = frozenset()
) -> list[Outcome]:
    outcomes = []
    for skip_bad in (False, True):
        reference = _outcome(path, blocks=False, skip_bad=skip_bad, channel=channel, rig_ids=rig_ids)
        assert _outcome(path, blocks=True, skip_bad=skip_bad, channel=channel, rig_ids=rig_ids) == reference
        outcomes.append(reference)
    return outcomes


def _write(path: Path, frames: list[can.Message]) -> None:
    with can.Logger(str(path)) as writer:
        for m in frames:
            writer.on_message_received(m)


def test_a_recorded_rig_log_reads_frame_for_frame_as_python_can_reads_it(
    tmp_path: Path, rig: RigFrames
) -> None:
    src = tmp_path / "rig.log"
    frames = [m for k in range(3000) for m in rig.tick(k, 1.7e9 + k * 1e-3)]
    _write(src, frames)
    blocks = [_fields(m) for m in LogFrames(src, False, rig_ids={m.arbitration_id for m in frames})]
    with can.CanutilsLogReader(str(src)) as reader:
        assert blocks == [_fields(m) for m in reader]
    assert len(blocks) == len(frames) > log_blocks.BLOCK_LINES
    _same_both_ways(src)


def test_every_plain_record_is_a_block_match_and_the_others_are_not() -> None:
    # The block path must take the common records (or it is no faster) and nothing that
    # python-can parses differently or refuses.
    assert all(PLAIN_LINE.match(line) for line in PLAIN_LINES)
    assert not any(PLAIN_LINE.match(line) for line in OTHER_LINES if line.strip())
    assert not any(PLAIN_LINE.match(line) for line in BAD_LINES[:9] + BAD_LINES[12:])


@pytest.mark.parametrize("line", GOOD_LINES, ids=range(len(GOOD_LINES)))
def test_each_kind_of_record_reads_as_python_can_reads_it(tmp_path: Path, line: str) -> None:
    src = tmp_path / "in.log"
    src.write_text("(3.000000) vcan0 100#00 R\n" + line + "(3.000000) vcan0 100#01 R\n")
    strict, _ = _same_both_ways(src)
    assert strict[0] != "error"


@pytest.mark.parametrize("line", BAD_LINES, ids=range(len(BAD_LINES)))
@pytest.mark.parametrize("where", ["inside", "last"])
def test_each_bad_record_fails_or_counts_as_with_python_can(tmp_path: Path, line: str, where: str) -> None:
    src = tmp_path / "in.log"
    good = "".join(f"({10 + k:.6f}) vcan0 100#{k:02X} R\n" for k in range(3))
    bad = line.replace("(5.000000)", "(10.5)")
    src.write_text(good + bad + good.replace("(1", "(2") if where == "inside" else good + bad)
    strict, lenient = _same_both_ways(src)
    assert strict[0] == "error"
    assert lenient[0] != "error"


@pytest.mark.parametrize("data", ["0", "00" * 65], ids=["half a byte", "65 bytes"])
def test_a_line_in_the_writers_form_that_is_not_a_plain_record_is_checked_as_one(
    tmp_path: Path, data: str
) -> None:
    # WRITTEN_LINE takes data of any length: such a line, amid lines it matches, must still
    # fail (or be counted) as python-can's reader has it.
    src = tmp_path / "in.log"
    good = [f"({10 + k}.000000) vcan0 100#{k:02X} R\n" for k in range(4)]
    lines = [*good[:2], f"(11.500000) vcan0 100#{data} R\n", *good[2:]]
    assert all(log_blocks.WRITTEN_LINE.match(line) for line in lines)
    src.write_text("".join(lines))
    strict, lenient = _same_both_ways(src)
    assert strict[0] == "error" and "line 3" in str(strict[1])
    assert lenient[1] == 1 and len(lenient[0]) == 4


def test_a_record_cut_off_at_the_end_of_the_file_is_bad_in_both_readers(tmp_path: Path) -> None:
    src = tmp_path / "in.log"
    src.write_text("(1.000000) vcan0 100#00 R\n(1.000100) vcan0 100#0011 R")
    strict, lenient = _same_both_ways(src)
    assert strict[0] == "error" and "line 2: truncated record" in str(strict[1])
    assert lenient[1] == 1


def test_channels_are_named_and_chosen_as_with_python_can(tmp_path: Path) -> None:
    src = tmp_path / "in.log"
    src.write_text("".join(f"({k}.0) {'can0' if k % 2 else '1'} 101#00 R\n" for k in range(1, 9)))
    # python-can reads channel "1" as the number 1, which the log names "1".
    strict, _ = _same_both_ways(src, channel="1")
    assert [f[1][5] for f in strict[0]] == [1, 1, 1, 1]
    assert strict[4] == 4
    strict, _ = _same_both_ways(src, channel="can1")
    assert "no frames on channel can1 (its channels: 1, can0)" in str(strict[1])
    rig_on_two = tmp_path / "two.log"
    rig_on_two.write_text("(1.0) can0 100#00 R\n(2.0) can1 100#00 R\n(3.0) can2 100#00 R\n")
    strict, _ = _same_both_ways(rig_on_two, rig_ids=frozenset({0x100}))
    assert "on 3 channels: can0, can1, can2" in str(strict[1])


@settings(max_examples=150)
@given(
    lines=st.lists(st.sampled_from(GOOD_LINES + BAD_LINES), max_size=30),
    last_newline=st.booleans(),
    block=st.integers(1, 5),
)
def test_any_mix_of_records_across_block_boundaries_reads_as_with_python_can(
    tmp_path_factory: pytest.TempPathFactory, lines: list[str], last_newline: bool, block: int
) -> None:
    src = tmp_path_factory.mktemp("mix") / "in.log"
    text = "".join(lines)
    src.write_text(text if last_newline or not text else text[:-1])
    previous = log_blocks.BLOCK_LINES
    log_blocks.BLOCK_LINES = block
    try:
        _same_both_ways(src)
    finally:
        log_blocks.BLOCK_LINES = previous


#: Lines of the block path whose frames python-can's writer writes back as they are, and
#: some it writes otherwise (short or long timestamps, lower case, no direction, a
#: channel of digits, a leading zero, ten digits before the point from 2000000000 on).
REUSABLE_LINES = (
    "(0.000000) can0 7FF# T\n",
    "(1.000000) vcan0 100#0011223344556677 R\n",
    "(123456789.000001) can-x_(1)# 1AB#FF00 R\n",
    "(1999999999.999999) vcan0 100#00 R\n",
)
REWRITTEN_LINES = (
    "(1.5) vcan0 100#00 R\n",
    "(1.0000001) vcan0 100#00 R\n",
    "(01.000000) vcan0 100#00 R\n",
    "(2000000000.000001) vcan0 100#00 R\n",
    "(4000000000.000001) vcan0 100#00 R\n",
    "(1.000000) vcan0 1ab#00 R\n",
    "(1.000000) vcan0 100#ab R\n",
    "(1.000000) vcan0 100#00 r\n",
    "(1.000000) vcan0 100#00\n",
    "(1.000000) 1 100#00 R\n",
)


def test_a_replay_writes_a_frames_own_line_only_where_python_can_writes_that_line(tmp_path: Path) -> None:
    # The block reader hands the writer a frame's own line to copy (no formatting): each
    # must be exactly what python-can's writer makes of the frame, and the lines it would
    # write differently must be formatted again.
    src = tmp_path / "in.log"
    src.write_text("".join(REUSABLE_LINES + REWRITTEN_LINES))
    msgs = list(LogFrames(src, False, None))  # the timestamps jump: no gap check
    kept = [getattr(m, "line", None) for m in msgs]
    assert kept == list(REUSABLE_LINES) + [None] * len(REWRITTEN_LINES)
    ours, theirs = tmp_path / "ours.log", tmp_path / "theirs.log"
    writer = CandumpWriter(ours)
    writer.on_messages(msgs)
    writer.stop()
    _write(theirs, msgs)
    assert ours.read_bytes() == theirs.read_bytes()
    assert ours.read_text().splitlines(keepends=True)[: len(REUSABLE_LINES)] == list(REUSABLE_LINES)


@pytest.mark.parametrize("line", REUSABLE_LINES + REWRITTEN_LINES)
def test_a_line_is_kept_by_either_block_expression_by_the_same_rules(tmp_path: Path, line: str) -> None:
    # Alone after a line in the writer's form, each line is matched by WRITTEN_LINE when it
    # is of that form too, by PLAIN_LINE otherwise: the frame keeps its line alike.
    src = tmp_path / "in.log"
    src.write_text("(0.000000) vcan0 100#00 R\n" + line)
    reader = LogFrames(src, False, None)
    msgs = list(reader)
    assert getattr(msgs[1], "line", None) == (line if line in REUSABLE_LINES else None)
    assert _fields(msgs[1]) == _fields(next(iter(can.CanutilsLogReader(file=io.StringIO(line)))))


def test_a_frame_stamped_below_the_writers_floor_is_not_written_as_its_line(tmp_path: Path) -> None:
    src = tmp_path / "in.log"
    src.write_text("(2.000000) vcan0 100#00 R\n(1.000000) vcan0 100#01 R\n")
    msgs = list(LogFrames(src, False))
    assert all(getattr(m, "line", None) is not None for m in msgs)
    ours, theirs = tmp_path / "ours.log", tmp_path / "theirs.log"
    writer = CandumpWriter(ours)
    writer.on_messages(msgs)
    writer.stop()
    _write(theirs, msgs)
    assert ours.read_text() == theirs.read_text() == "(2.000000) vcan0 100#00 R\n(2.000000) vcan0 100#01 R\n"


#: Steps between the timestamps of consecutive lines, s: a frame a µs or a ms on, one
#: stamped earlier (out of order), one beyond the clock's limit (a bad record), the same time.
STEPS = (1e-3, 1e-6, 0.0, -2e-3, 61.0, 0.25)


def _chunked(path: Path, *, blocks: bool, skip_bad: bool, size: int, channel: str | None) -> Outcome:
    frames = LogFrames(path, skip_bad, channel=channel, rig_ids=frozenset({0x100, 0x110}), blocks=blocks)
    got: list[tuple[int, tuple[object, ...]]] = []
    try:
        for times, msgs in frames.timed_chunks(size):
            assert len(times) == len(msgs) <= size
            got.extend((t, _fields(m)) for t, m in zip(times, msgs, strict=True))
    except LogError as err:
        return ("error", str(err), frames.bad_records, len(got))
    return (got, frames.bad_records, frames.clock.out_of_order, frames.other_channels, frames.channels)


@settings(max_examples=150)
@given(
    start=st.sampled_from([0.0, 10.5, 1.7e9]),
    steps=st.lists(st.sampled_from(STEPS), min_size=1, max_size=40),
    on_second=st.sets(st.integers(0, 39), max_size=3),
    idents=st.lists(st.sampled_from([0x100, 0x110, 0x7FF]), min_size=40, max_size=40),
    size=st.integers(1, 8),
    channel=st.sampled_from([None, "vcan0"]),
)
def test_chunks_judged_at_once_give_the_frames_times_and_errors_of_each_judged_alone(
    tmp_path_factory: pytest.TempPathFactory,
    start: float,
    steps: list[float],
    on_second: set[int],
    idents: list[int],
    size: int,
    channel: str | None,
) -> None:
    # Lines in the writer's form: the block reader's plain frames, which a chunk judges at
    # once unless one of them must be judged alone (a jump, a rig ID on a second channel).
    src = tmp_path_factory.mktemp("chunks") / "in.log"
    t = start
    lines = []
    for k, step in enumerate(steps):
        t = max(t + step, 0.0)
        bus = "vcan1" if k in on_second else "vcan0"
        lines.append(f"({t:.6f}) {bus} {idents[k]:03X}#{k:02X} R\n")
    src.write_text("".join(lines))
    for skip_bad in (False, True):
        reference = _chunked(src, blocks=False, skip_bad=skip_bad, size=size, channel=channel)
        assert _chunked(src, blocks=True, skip_bad=skip_bad, size=size, channel=channel) == reference


def test_a_chunk_of_plain_frames_is_judged_at_once(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # Without this the test above could pass with every chunk judged frame by frame.
    src = tmp_path / "in.log"
    src.write_text("".join(f"({1.0 + k * 1e-3:.6f}) vcan0 100#{k % 256:02X} R\n" for k in range(300)))
    alone: list[int] = []
    each = LogFrames._take_each

    def counted(self: LogFrames, batch: list[can.Message], *args: object) -> object:
        alone.append(len(batch))
        return each(self, batch, *args)  # type: ignore[arg-type]

    monkeypatch.setattr(LogFrames, "_take_each", counted)
    chunks = list(LogFrames(src, False, rig_ids=frozenset({0x100})).timed_chunks(128))
    assert [len(msgs) for _, msgs in chunks] == [128, 128, 44]
    assert alone == []
    assert chunks[0][0][:3] == [0, 1_000_000, 2_000_000]


@pytest.mark.parametrize("size", [1, 2, 3])
def test_a_rig_message_on_a_second_channel_is_refused_when_a_chunk_of_it_is_judged_at_once(
    tmp_path: Path, size: int
) -> None:
    # Chunks of two: the second holds the rig message on can1 alone, one channel, plain.
    src = tmp_path / "in.log"
    src.write_text("(1.0) can0 100#00 R\n(1.1) can0 7FF#00 R\n(1.2) can1 100#00 R\n(1.3) can1 100#01 R\n")
    for skip_bad in (False, True):
        reference = _chunked(src, blocks=False, skip_bad=skip_bad, size=size, channel=None)
        assert reference[0] == "error" and "on 2 channels: can0, can1" in str(reference[1])
        assert _chunked(src, blocks=True, skip_bad=skip_bad, size=size, channel=None) == reference
