"""Recorded logs: every python-can format reads back, decodes, and passes its E2E checks."""

from __future__ import annotations

import threading
from collections import defaultdict
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from cantools.autosar.end_to_end import check_profile2_crc

from clutch_gateway.dbc.e2e import counter_of, data_id
from clutch_gateway.plant.errors import OutputError
from clutch_gateway.plant.frames import RigFramer
from clutch_gateway.plant.recorder import open_log_writer, record_scenario
from clutch_gateway.plant.sensors import CHANNELS

DURATION = 0.2  # s: 200 ticks, 3 frames per tick plus a speeds frame every 10


def _read(path: Path) -> list[can.Message]:
    with can.LogReader(str(path)) as reader:
        return list(reader)


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf", ".csv", ".trc"])
def test_log_reads_back_decodes_and_checks(
    record_log,
    db: cantools.database.can.Database,  # type: ignore[no-untyped-def]
    suffix: str,
) -> None:
    frames = _read(record_log("step", suffix, duration=DURATION))
    assert len(frames) == 3 * 200 + 20
    last_counter: dict[int, int] = {}
    per_id: dict[int, list[float]] = defaultdict(list)
    for frame in frames:
        msg = db.get_message_by_frame_id(frame.arbitration_id)
        msg.decode(frame.data)
        assert check_profile2_crc(bytes(frame.data), data_id(msg)), msg.name
        c = counter_of(frame.data)
        if frame.arbitration_id in last_counter:
            assert c == (last_counter[frame.arbitration_id] + 1) % 16, msg.name
        last_counter[frame.arbitration_id] = c
        per_id[frame.arbitration_id].append(frame.timestamp)
    for frame_id, stamps in per_id.items():
        period = db.get_message_by_frame_id(frame_id).cycle_time * 1e-3
        assert np.allclose(np.diff(stamps), period, atol=1e-5)


def test_timestamps_follow_scenario_time(record_log, db: cantools.database.can.Database) -> None:  # type: ignore[no-untyped-def]
    frames = _read(record_log("step", ".log", duration=DURATION))
    solenoid = [f for f in frames if f.arbitration_id == db.get_message_by_name("RIG_Solenoid").frame_id]
    # Tick k is reported at k ms, each frame stamped as it completes on a 1 Mbit/s bus.
    assert solenoid[0].timestamp == pytest.approx(111e-6, abs=2e-6)
    assert solenoid[150].timestamp == pytest.approx(0.150 + 111e-6, abs=2e-6)
    stamps = [f.timestamp for f in frames]
    assert stamps == sorted(stamps)


def test_same_seed_same_log_other_seed_other_noise(record_log) -> None:  # type: ignore[no-untyped-def]
    a = record_log("step", ".log", duration=DURATION, seed=5).read_bytes()
    again = record_log("step", ".csv", duration=DURATION, seed=5)
    b = record_log("step", ".log", duration=DURATION, seed=6).read_bytes()
    assert a != b
    # Same seed through another format: same frames.
    frames_a = [
        (f.arbitration_id, bytes(f.data))
        for f in _read(record_log("step", ".log", duration=DURATION, seed=5))
    ]
    frames_c = [(f.arbitration_id, bytes(f.data)) for f in _read(again)]
    assert frames_a == frames_c


def test_mismatch_changes_the_plant_reproducibly(record_log, db: cantools.database.can.Database) -> None:  # type: ignore[no-untyped-def]
    def ps3_at_fill(path: Path) -> list[float]:
        pid = db.get_message_by_name("RIG_PressuresA").frame_id
        return [db.decode_message(pid, f.data)["PS3"] for f in _read(path) if f.arbitration_id == pid]

    nominal = ps3_at_fill(record_log("step", ".log", seed=1))
    wrong = ps3_at_fill(record_log("step", ".log", seed=1, mismatch=0.1))
    assert len(nominal) == len(wrong)
    assert max(abs(a - b) for a, b in zip(nominal, wrong, strict=True)) > 0.01


@pytest.mark.parametrize("name", ["out.xyz", "missing-dir/out.log"])
def test_unwritable_outputs_are_output_errors(tmp_path: Path, name: str) -> None:
    with pytest.raises(OutputError, match="cannot write"):
        open_log_writer(tmp_path / name)


def test_out_of_range_values_are_clamped_and_counted(db: cantools.database.can.Database) -> None:
    framer = RigFramer(db)
    row = np.zeros(len(CHANNELS))
    row[CHANNELS.index("ps3_a")] = 5.0e6  # above the 4 MPa full scale
    row[CHANNELS.index("current_b")] = -0.01  # a noisy zero current
    frames = {f.arbitration_id: f for f in framer.frames(np.array([0]), row[None, :], np.zeros(1))}
    pressures = db.decode_message(
        "RIG_PressuresA", frames[db.get_message_by_name("RIG_PressuresA").frame_id].data
    )
    solenoid = db.decode_message("RIG_Solenoid", frames[db.get_message_by_name("RIG_Solenoid").frame_id].data)
    assert pressures["PS3"] == pytest.approx(3.9955)
    assert solenoid["CurrentB"] == 0.0
    assert framer.clamped == 2


def test_one_tick_at_a_time_gives_the_frames_of_a_block(db: cantools.database.can.Database) -> None:
    rng = np.random.default_rng(5)
    measured = rng.uniform(0, 1.0e6, (25, len(CHANNELS)))
    ticks = np.arange(25)
    times = ticks * 1e-3
    block = RigFramer(db).frames(ticks, measured, times)
    framer = RigFramer(db)
    single = [
        m for k in range(25) for m in framer.frames(ticks[k : k + 1], measured[k : k + 1], times[k : k + 1])
    ]
    assert [(m.arbitration_id, bytes(m.data), m.timestamp) for m in single] == [
        (m.arbitration_id, bytes(m.data), m.timestamp) for m in block
    ]


def test_a_sqlite_recording_holds_every_frame_it_reports(tmp_path: Path) -> None:
    # python-can's SqliteWriter dropped what it still had queued when stopped.
    path = tmp_path / "x.db"
    summary = record_scenario("step", path, duration=1.0)
    assert summary.frames == 3 * 1000 + 100
    with can.SqliteReader(str(path)) as reader:
        assert len(reader) == summary.frames
        assert sum(1 for _ in reader) == summary.frames


def test_a_stop_flag_ends_the_recording_at_a_block_with_the_log_complete(tmp_path: Path) -> None:
    from clutch_gateway.dbc import load_database
    from clutch_gateway.plant.parameters import load_parameter_sets
    from clutch_gateway.plant.recorder import BLOCK_TICKS, record
    from clutch_gateway.plant.rig import TICK, Rig
    from clutch_gateway.plant.scenario import load_scenario

    stop = threading.Event()
    reached: list[float] = []

    def progress(t: float) -> None:
        reached.append(t)
        if len(reached) == 2:
            stop.set()

    path = tmp_path / "x.blf"
    rig = Rig(load_scenario("step"), load_parameter_sets())
    summary = record(rig, RigFramer(load_database()), path, 3.0, stop=stop, progress=progress)
    assert summary.interrupted
    assert reached == [BLOCK_TICKS * TICK, 2 * BLOCK_TICKS * TICK]
    assert summary.duration == pytest.approx(2 * BLOCK_TICKS * TICK)
    assert len(_read(path)) == summary.frames == 2 * (3 * BLOCK_TICKS + BLOCK_TICKS // 10)


@pytest.mark.parametrize("suffix", [".log", ".asc"])
@pytest.mark.parametrize("sensor_faults", [(), ("offset:ps4_a=0.05MPa@0.5",)],
                         ids=["no faults", "sensor fault"])
def test_without_frame_faults_the_log_is_written_from_blocks_with_the_frames_messages_give(
    tmp_path: Path, suffix: str, sensor_faults: tuple[str, ...]
) -> None:
    from clutch_gateway.dbc import load_database
    from clutch_gateway.plant.fault_grammar import parse_faults
    from clutch_gateway.plant.fault_injector import FaultInjector

    # A frame fault whose window opens after the recording ends changes no frame, but
    # sends every frame through a message: the oracle for the block path.
    never = "drop:RIG_PressuresA@5.0"
    assert not FaultInjector(parse_faults(sensor_faults), load_database()).has_frame_faults
    assert FaultInjector(parse_faults((*sensor_faults, never)), load_database()).has_frame_faults
    blocks, messages = tmp_path / f"blocks{suffix}", tmp_path / f"messages{suffix}"
    record_scenario("step", blocks, duration=1.5, seed=3, mismatch=0.05, faults=sensor_faults)
    record_scenario("step", messages, duration=1.5, seed=3, mismatch=0.05, faults=(*sensor_faults, never))
    if suffix == ".log":
        assert blocks.read_bytes() == messages.read_bytes()
    else:
        # An ASC file's header carries the time it was written.
        def frames(path: Path) -> list[tuple[float, int, bytes]]:
            return [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in _read(path)]

        assert frames(blocks) == frames(messages)
        assert len(frames(blocks)) == 3 * 1500 + 150
