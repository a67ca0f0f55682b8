"""Log time: one set of rules for replay and check, in integer ns from the first frame.

The same frames stamped from 0 s or from an epoch must be the same inputs to the gateway,
and ``check`` must take time as ``replay`` does (gaps, frames out of order).
"""

from __future__ import annotations

from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from clutch_gateway.gateway.cli import main
from clutch_gateway.gateway.config import GatewayConfig
from clutch_gateway.gateway.errors import LogError
from clutch_gateway.gateway.logcheck import check_log
from clutch_gateway.gateway.logs import MAX_GAP, LogClock
from clutch_gateway.gateway.replay import replay
from clutch_gateway.plant.recorder import record_scenario

from .conftest import RigFrames

#: Origins of the same log: scenario time, an hour-scale offset, days, and the Unix epoch now.
SHIFTS = (0.0, 1e3, 1e6, 1.7e9)
SECONDS = 1.0


def _read(path: Path) -> list[can.Message]:
    with can.LogReader(str(path)) as reader:
        return list(reader)


def _shifted(frames: list[can.Message], shift: float, path: Path) -> Path:
    with can.Logger(str(path)) as writer:
        for m in frames:
            writer.on_message_received(
                can.Message(
                    timestamp=m.timestamp + shift,
                    arbitration_id=m.arbitration_id,
                    is_extended_id=m.is_extended_id,
                    data=m.data,
                    channel=m.channel,
                    is_rx=m.is_rx,
                )
            )
    return path


@pytest.fixture(scope="module")
def step_frames(tmp_path_factory: pytest.TempPathFactory) -> list[can.Message]:
    """One second of the rig's ``step``, as recorded from scenario time 0."""
    log = tmp_path_factory.mktemp("step") / "step.log"
    record_scenario("step", log, duration=SECONDS, seed=0, mismatch=0.05)
    return _read(log)


@pytest.mark.slow
@pytest.mark.parametrize("suffix", [".log", ".blf", ".trc"])
def test_the_same_frames_from_any_origin_give_the_same_estimates(
    tmp_path: Path, db: cantools.database.can.Database, step_frames: list[can.Message], suffix: str
) -> None:
    # At 1.7e9 s the gateway saw dt jitter of 0.2 us and sent its status frames twice, 1 ms
    # apart: 42 TCU_GatewayStatus frames in 3 s instead of 30, and other UKF estimates.
    config = GatewayConfig(estimators={"A": "ukf", "B": "ukf"})
    tcu = {m.frame_id: m.name for m in db.messages if m.name.startswith("TCU_")}
    runs = {}
    for shift in SHIFTS:
        src = _shifted(step_frames, shift, tmp_path / f"in{shift:.0f}{suffix}")
        out = tmp_path / f"out{shift:.0f}.log"
        result = replay(src, out, config, db=db)
        sent = [(tcu[m.arbitration_id], bytes(m.data)) for m in _read(out) if m.arbitration_id in tcu]
        runs[shift] = (result, sent)
    reference, sent0 = runs[0.0]
    assert sum(name == "TCU_GatewayStatus" for name, _ in sent0) == round(SECONDS / 0.1)
    for shift, (result, sent) in runs.items():
        assert sent == sent0, f"shift {shift:g} s: other frames out"
        assert (result.ticks, result.frames_in, result.frames_out) == (
            reference.ticks, reference.frames_in, reference.frames_out
        )
        assert result.counts == reference.counts
        for clutch, series in result.series.items():
            ref = reference.series[clutch]
            np.testing.assert_array_equal(series.pressure, ref.pressure)
            np.testing.assert_array_equal(series.status, ref.status)
            # Log time stays the log's own (the report's phases and plot are in it); a BLF
            # cannot date its start before 1980, so only the time since the start is compared.
            np.testing.assert_allclose(series.time - result.start, ref.time - reference.start, atol=1e-6)


@pytest.mark.parametrize("shift", SHIFTS)
def test_log_time_is_whole_microseconds_from_the_first_frame(shift: float) -> None:
    # Stamps on a microsecond grid, as candump, ASC and TRC carry them, 3 days long.
    offsets_us = [0, 1, 499, 500, 501, 999_999, 1_000_000, 259_200_000_001]
    clock = LogClock(max_gap=None)
    taken = [clock.take(shift + us * 1e-6) for us in offsets_us]
    assert taken == [us * 1000 for us in offsets_us]
    assert clock.origin == shift


def test_a_frame_stamped_earlier_is_counted_and_taken_at_the_latest_time() -> None:
    clock = LogClock()
    assert [clock.take(t) for t in (5.0, 5.002, 5.001, 5.003)] == [0, 2_000_000, 2_000_000, 3_000_000]
    assert clock.out_of_order == 1


def _speeds_log(rig: RigFrames, path: Path, stamps: list[float]) -> Path:
    """A candump log of RIG_Speeds at ``stamps``, written as given (python-can's writer
    replaces a stamp earlier than the first frame's with the first)."""
    frames = [rig.frame("RIG_Speeds", t) for t in stamps]
    path.write_text("".join(f"({m.timestamp:.6f}) can0 {m.arbitration_id:03X}#{m.data.hex().upper()}\n"
                            for m in frames))
    return path


def test_check_and_replay_refuse_the_same_jump(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, echo: str
) -> None:
    # A jump over MAX_GAP failed replay and passed check.
    stamps = [0.01 * k for k in range(10)] + [0.09 + MAX_GAP + 1.0]
    src = _speeds_log(rig, tmp_path / "in.log", stamps)
    config = GatewayConfig(estimators={"A": "echo", "B": "echo"})
    with pytest.raises(LogError, match=r"in\.log, line 11: timestamp .* after the latest frame") as replayed:
        replay(src, None, config, db=db)
    with pytest.raises(LogError) as checked:
        check_log(db, src)
    assert str(checked.value) == str(replayed.value)


def test_check_counts_frames_out_of_order_and_never_a_negative_period(
    tmp_path: Path,
    db: cantools.database.can.Database,
    rig: RigFrames,
    echo: str,
    capsys: pytest.CaptureFixture[str],
) -> None:
    # check printed a period of -10 ms for timestamps going backwards, and no count.
    stamps = [1.0 - 0.01 * k for k in range(12)]
    src = _speeds_log(rig, tmp_path / "in.log", stamps)
    main(["check", str(src)])
    out = capsys.readouterr().out
    speeds_row = next(line for line in out.splitlines() if line.startswith("RIG_Speeds"))
    assert speeds_row.split()[2] == "0.000"
    assert "out of order 11" in out
    result = check_log(db, src)
    speeds = result.messages["RIG_Speeds"]
    assert result.out_of_order == 11
    assert speeds.mean_period == 0.0
    replayed = replay(src, None, GatewayConfig(estimators={"A": "echo", "B": "echo"}), db=db)
    assert replayed.reordered == result.out_of_order


@settings(max_examples=200)
@given(
    start=st.sampled_from([0.0, 1.0, 1.7e9]),
    steps=st.lists(
        st.sampled_from([0.0, 1e-6, 1e-3, -1e-3, -5.0, 59.999999, 60.0, 60.000001, 61.0]), max_size=40
    ),
    max_gap=st.sampled_from([None, MAX_GAP, 0.5]),
)
def test_advance_is_problem_then_take_in_one_call(
    start: float, steps: list[float], max_gap: float | None
) -> None:
    # What the replay's per-frame path uses must keep the two-step rule's every outcome.
    one, two = LogClock(max_gap), LogClock(max_gap)
    t = start
    for step in [0.0, *steps]:
        t += step
        got = one.advance(t)
        if two.problem(t) is None:
            assert got == two.take(t)
        else:
            assert got is None
        assert (one.origin, one.out_of_order, one._latest_us) == (
            two.origin,
            two.out_of_order,
            two._latest_us,
        )


@settings(max_examples=200)
@given(
    start=st.sampled_from([0.0, 1.0, 1.7e9]),
    first=st.lists(st.sampled_from([0.0, 1e-6, 1e-3, -1e-3]), max_size=5),
    steps=st.lists(
        st.sampled_from([0.0, 1e-6, 1e-3, -1e-3, -5.0, 59.999999, 60.0, 60.000001, 61.0]),
        min_size=1,
        max_size=40,
    ),
    max_gap=st.sampled_from([None, MAX_GAP, 0.5]),
)
def test_advance_all_is_advance_of_each_or_takes_nothing(
    start: float, first: list[float], steps: list[float], max_gap: float | None
) -> None:
    # What a chunk of the replay's frames is judged by at once: each frame's advance, or
    # None, leaving the clock as it was, when one of them would be None.
    one, each = LogClock(max_gap), LogClock(max_gap)
    stamps = np.cumsum([start, *first]).tolist()
    for t in stamps[: len(first)]:
        assert one.advance(t) == each.advance(t) is not None
    chunk = np.cumsum([stamps[-1], *steps]).tolist()[1:]
    state = (one.origin, one.out_of_order, one._latest_us)
    got = one.advance_all(chunk)
    expected = [each.advance(t) for t in chunk]
    if None in expected:
        assert got is None
        assert (one.origin, one.out_of_order, one._latest_us) == state
    else:
        assert got == expected
        assert (one.origin, one.out_of_order, one._latest_us) == (
            each.origin,
            each.out_of_order,
            each._latest_us,
        )
