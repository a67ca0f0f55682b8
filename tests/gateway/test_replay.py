"""Log replay: the core on log time, frames interleaved, foreign frames passed through, bad lines named."""

from __future__ import annotations

import gzip
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
import pytest

from clutch_gateway.gateway import replay as replay_module
from clutch_gateway.gateway.cli import main
from clutch_gateway.gateway.config import GatewayConfig
from clutch_gateway.gateway.errors import LogError
from clutch_gateway.gateway.estimators.base import Status
from clutch_gateway.gateway.replay import replay

from .conftest import RigFrames

T0 = 100.0
TICKS = 30
RATE = 1000.0


def _rig_log(rig: RigFrames, path: Path, extra: list[can.Message] | None = None) -> list[can.Message]:
    """Write TICKS rig ticks (PS4 of clutch A ramping) plus ``extra`` to ``path``; return what was written."""
    frames = []
    for k in range(TICKS):
        ramp = {"RIG_PressuresA": {"PS4": 0.5 + 0.01 * k, "PS3": 0.4 + 0.01 * k}}
        frames += rig.tick(k, T0 + k / RATE, ramp)
    frames += extra or []
    frames.sort(key=lambda m: m.timestamp)
    with can.Logger(str(path)) as writer:
        for m in frames:
            writer.on_message_received(m)
    return frames


def _read(path: Path) -> list[can.Message]:
    with can.LogReader(str(path)) as reader:
        return list(reader)


def _config(**kw: Any) -> GatewayConfig:
    return GatewayConfig(estimators={"A": "echo", "B": "echo"}, rate_hz=RATE, **kw)


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf", ".csv", ".trc"])
def test_replay_interleaves_the_gateways_frames(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, echo: str, suffix: str
) -> None:
    src, out = tmp_path / f"in{suffix}", tmp_path / f"out{suffix}"
    written = _rig_log(rig, src)
    result = replay(src, out, _config(), db=db)
    assert result.frames_in == len(written)
    tcu_ids = {m.frame_id for m in db.messages if m.name.startswith("TCU_")}
    got = _read(out)
    inputs = [m for m in got if m.arbitration_id not in tcu_ids]
    gateway = [m for m in got if m.arbitration_id in tcu_ids]
    assert [bytes(m.data) for m in inputs] == [bytes(m.data) for m in written]
    # Ticks from the first frame's time to the last one's, one estimate per clutch each,
    # the status and its two health frames (0.1 s period) at the first.
    t_first = _read(src)[0].timestamp
    ticks = int((written[-1].timestamp - written[0].timestamp) * RATE) + 1
    assert result.ticks == ticks
    assert len(gateway) == result.frames_out == 2 * ticks + 3
    stamps = np.array([m.timestamp for m in got])
    assert np.all(np.diff(stamps) >= 0)
    est_a = [m for m in gateway if m.arbitration_id == db.get_message_by_name("TCU_EstimateA").frame_id]
    np.testing.assert_allclose([m.timestamp for m in est_a], t_first + np.arange(ticks) / RATE, atol=2e-6)
    # Every gateway frame of tick k follows the inputs stamped up to its time, and precedes later ones.
    for i, m in enumerate(got):
        if m.arbitration_id in tcu_ids:
            assert all(g.timestamp <= m.timestamp + 1e-6 for g in got[:i])
            assert all(
                g.timestamp > m.timestamp - 1e-6 for g in got[i + 1 :] if g.arbitration_id not in tcu_ids
            )


def test_series_hold_truth_measurement_and_estimate(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, echo: str
) -> None:
    src = tmp_path / "in.log"
    _rig_log(rig, src)
    series = replay(src, None, _config(), db=db).series["A"]
    assert series.time.shape == series.ps3.shape == series.pressure.shape == series.status.shape
    # Ticks start at the first frame (the solenoid's, 50 µs into rig tick 0): the first
    # has no PS4 yet, and tick k sees the PS4 of rig tick k - 1 (stamped 100 µs into it).
    assert series.status[0] == int(Status.INIT)
    assert (series.status[1:] == int(Status.OK)).all()
    k = np.arange(1, len(series.time))
    np.testing.assert_allclose(series.ps4[1:], (0.5 + 0.01 * (k - 1)) * 1e6, atol=1.0)
    np.testing.assert_allclose(series.ps3[1:], (0.4 + 0.01 * (k - 1)) * 1e6, atol=1.0)
    np.testing.assert_allclose(series.pressure[1:], series.ps4[1:])
    np.testing.assert_allclose(series.std[1:], 1e3)
    assert np.isnan(series.pressure[0]) and np.isnan(series.ps4[0])


def _foreign(t: float) -> list[can.Message]:
    return [
        can.Message(timestamp=t, arbitration_id=0x7FF, is_extended_id=False, data=bytes(8), channel="vcan0"),
        can.Message(timestamp=t, arbitration_id=0x1234, is_extended_id=True, data=bytes(8), channel="vcan0"),
        can.Message(timestamp=t, is_error_frame=True, channel="vcan0", dlc=8, data=bytes(8)),
        can.Message(
            timestamp=t, arbitration_id=0x110, is_extended_id=False, is_remote_frame=True, channel="vcan0"
        ),
        can.Message(
            timestamp=t,
            arbitration_id=0x110,
            is_extended_id=False,
            is_fd=True,
            data=bytes(12),
            channel="vcan0",
        ),
    ]


@pytest.mark.parametrize("suffix", [".log", ".blf"])
def test_foreign_frames_are_counted_and_passed_through(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, echo: str, suffix: str
) -> None:
    src, out = tmp_path / f"in{suffix}", tmp_path / f"out{suffix}"
    _rig_log(rig, src, _foreign(T0 + 0.0105))
    result = replay(src, out, _config(), db=db)
    c = result.counts.inputs
    assert (c.unknown, c.error_frames, c.remote_frames, c.fd_frames) == (2, 1, 1, 1)
    got = _read(out)
    assert sum(m.is_error_frame for m in got) == 1
    assert sum(m.is_remote_frame for m in got) == 1
    assert sum(m.is_fd for m in got) == 1
    assert sum(m.arbitration_id in (0x7FF, 0x1234) and not m.is_error_frame for m in got) == 2


def _broken_log(tmp_path: Path, rig: RigFrames, line: int, cut: int) -> Path:
    src = tmp_path / "in.log"
    _rig_log(rig, src)
    lines = src.read_text().splitlines(keepends=True)
    lines[line - 1] = lines[line - 1][:cut] + ("\n" if line < len(lines) else "")
    src.write_text("".join(lines))
    return src


def test_a_truncated_candump_line_is_a_log_error_naming_it(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, echo: str
) -> None:
    src = _broken_log(tmp_path, rig, line=7, cut=30)
    with pytest.raises(LogError, match=r"in\.log, line 7: not a candump -L record"):
        replay(src, None, _config(), db=db)


def test_a_last_line_cut_off_is_a_log_error_even_when_it_parses(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, echo: str
) -> None:
    src = tmp_path / "in.log"
    _rig_log(rig, src)
    text = src.read_text()
    n_lines = text.count("\n")
    src.write_text(text[: text.rindex("#") + 9])  # four whole data bytes of the last frame, no newline
    with pytest.raises(LogError, match=rf"line {n_lines}: truncated record \(no end of line\)"):
        replay(src, None, _config(), db=db)


def test_skip_bad_counts_bad_lines_and_goes_on(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, echo: str
) -> None:
    src = _broken_log(tmp_path, rig, line=7, cut=30)
    result = replay(src, None, _config(skip_bad=True), db=db)
    assert result.bad_records == 1 and not result.truncated
    assert result.frames_in == len(src.read_text().splitlines()) - 1


def test_a_corrupt_csv_record_names_its_line_or_ends_the_input(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, echo: str
) -> None:
    src = tmp_path / "in.csv"
    _rig_log(rig, src)
    lines = src.read_text().splitlines(keepends=True)
    lines[10] = lines[10][:-4] + "\n"
    src.write_text("".join(lines))
    with pytest.raises(LogError, match=r"in\.csv, line 11: unreadable record"):
        replay(src, None, _config(), db=db)
    result = replay(src, None, _config(skip_bad=True), db=db)
    assert (result.bad_records, result.truncated, result.frames_in) == (1, True, 9)


def test_cli_replay(tmp_path: Path, rig: RigFrames, echo: str, capsys: pytest.CaptureFixture[str]) -> None:
    src = _broken_log(tmp_path, rig, line=7, cut=30)
    assert main(["replay", str(src), "--estimator", "echo"]) == 1
    assert capsys.readouterr().err.startswith(f"error: {src}, line 7: ")
    assert (
        main(["replay", str(src), "--estimator", "echo", "--skip-bad", "--out", str(tmp_path / "o.asc")]) == 0
    )
    out = capsys.readouterr().out
    assert "bad records skipped 1" in out and "o.asc" in out
    assert main(["replay", str(tmp_path / "absent.log"), "--estimator", "echo"]) == 1
    assert capsys.readouterr().err.strip() == f"error: cannot read {tmp_path / 'absent.log'}: no such file"


def test_a_replay_without_series_keeps_none_and_otherwise_runs_the_same(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, echo: str
) -> None:
    src = tmp_path / "in.log"
    _rig_log(rig, src)
    full = replay(src, tmp_path / "full.log", _config(), db=db)
    lean = replay(src, tmp_path / "lean.log", _config(), db=db, series=False)
    assert dict(lean.series) == {}
    assert (lean.frames_in, lean.frames_out, lean.ticks, lean.counts) == (
        full.frames_in,
        full.frames_out,
        full.ticks,
        full.counts,
    )
    assert (tmp_path / "lean.log").read_bytes() == (tmp_path / "full.log").read_bytes()
    # The kept series are machine numbers, one value per tick.
    a = full.series["A"]
    assert a.time.dtype == a.pressure.dtype == np.float64 and a.status.dtype == a.source.dtype == np.int8
    assert len(a.time) == full.ticks


@pytest.mark.parametrize("stop_after", [None, 40])
def test_the_candump_output_is_what_python_cans_writer_writes_of_the_same_frames(
    tmp_path: Path,
    db: cantools.database.can.Database,
    rig: RigFrames,
    echo: str,
    monkeypatch: pytest.MonkeyPatch,
    stop_after: int | None,
) -> None:
    # A .log is written in blocks, from the core's (ID, payload) frames; a .log.gz by
    # python-can's writer, from messages: the same bytes, interrupted or not.
    src = tmp_path / "in.log"
    _rig_log(rig, src, [*_foreign(T0 + 0.0105), *_foreign(T0 + 0.02)])
    monkeypatch.setattr(replay_module, "PROGRESS_FRAMES", 1)
    results = []
    for name in ("out.log", "out.log.gz"):
        stop = threading.Event()
        calls = iter(range(1 << 30))

        def progress(_: float, stop: threading.Event = stop, calls: Iterator[int] = calls) -> None:
            if stop_after is not None and next(calls) >= stop_after:
                stop.set()

        results.append(replay(src, tmp_path / name, _config(), db=db, stop=stop, progress=progress))
    blocks, plain = results
    assert (blocks.interrupted, blocks.frames_in) == (plain.interrupted, plain.frames_in)
    assert blocks.interrupted == (stop_after is not None)
    written = (tmp_path / "out.log").read_bytes()
    assert written == gzip.decompress((tmp_path / "out.log.gz").read_bytes())
    assert written.count(b"\n") == blocks.frames_in + blocks.frames_out
    assert b" T\n" in written and b"20000080#" in written


@pytest.mark.parametrize("batch", [1, 7])
def test_the_series_are_the_same_whatever_the_batch_they_are_kept_in(
    tmp_path: Path,
    db: cantools.database.can.Database,
    rig: RigFrames,
    echo: str,
    monkeypatch: pytest.MonkeyPatch,
    batch: int,
) -> None:
    # One tick a batch is each tick's values put into the columns as the tick ends.
    src = tmp_path / "in.log"
    _rig_log(rig, src)
    whole = replay(src, None, _config(), db=db)
    assert whole.ticks < replay_module.SERIES_BATCH
    monkeypatch.setattr(replay_module, "SERIES_BATCH", batch)
    batched = replay(src, None, _config(), db=db)
    assert list(batched.series) == list(whole.series) == ["A", "B"]
    for clutch, s in whole.series.items():
        for name in ("time", "ps3", "ps4", "pressure", "std", "status", "source"):
            got, expected = getattr(batched.series[clutch], name), getattr(s, name)
            assert got.dtype == expected.dtype and len(got) == whole.ticks
            assert got.tobytes() == expected.tobytes(), (clutch, name)
    a = whole.series["A"]
    assert set(a.status) >= {int(Status.OK)} and np.isfinite(a.ps3[1:]).all()
