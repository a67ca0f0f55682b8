"""Fault injection: the grammar, what each fault does to a recorded log, and that the
gateway's own input checks count the frame faults exactly."""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from cantools.autosar.end_to_end import check_profile2_crc

from clutch_gateway import plant
from clutch_gateway.dbc import load_database
from clutch_gateway.dbc.e2e import counter_of, data_id
from clutch_gateway.gateway.config import load_config
from clutch_gateway.gateway.inputs import InputCounts
from clutch_gateway.gateway.replay import replay
from clutch_gateway.plant.cli import main
from clutch_gateway.plant.errors import ScenarioError
from clutch_gateway.plant.fault_grammar import (
    Fault,
    FaultError,
    FaultKind,
    Window,
    fault_from_table,
    parse_fault,
    parse_faults,
)
from clutch_gateway.plant.fault_injector import FaultInjector
from clutch_gateway.plant.frames import RigFramer
from clutch_gateway.plant.parameters import load_parameter_sets
from clutch_gateway.plant.realtime import broadcast
from clutch_gateway.plant.recorder import RecordSummary, record_scenario
from clutch_gateway.plant.rig import TICK, Rig
from clutch_gateway.plant.scenario import load_scenario, parse_scenario

#: Long enough for clutch A to be engaged (step at 1.0 s) when the dropout hits it.
DURATION = 1.4
#: Frame faults start here: well after the gateway has seen every message.
T = 0.5

STEP_TOML = Path(plant.__file__).parent / "scenarios" / "step.toml"

Recording = tuple[Path, RecordSummary]


def _record(path: Path, specs: Sequence[str], *, seed: int = 0, duration: float = DURATION) -> RecordSummary:
    return record_scenario("step", path, duration=duration, seed=seed, faults=specs)


def _read(path: Path) -> list[can.Message]:
    with can.LogReader(str(path)) as reader:
        return list(reader)


def _gateway_counts(path: Path) -> InputCounts:
    return replay(path, None, load_config({"estimator": "model"}, {}, None)).counts.inputs


@pytest.fixture(scope="module")
def recorder(tmp_path_factory: pytest.TempPathFactory) -> Callable[..., Recording]:
    """Record the step scenario with some faults (cached per argument set)."""
    cache: dict[tuple[tuple[str, ...], int], Recording] = {}

    def _get(*specs: str, seed: int = 0) -> Recording:
        key = (specs, seed)
        if key not in cache:
            path = tmp_path_factory.mktemp("faults") / "rig.log"
            cache[key] = (path, _record(path, specs, seed=seed))
        return cache[key]

    return _get


@pytest.fixture(scope="module")
def baseline(recorder: Callable[..., Recording]) -> list[can.Message]:
    return _read(recorder()[0])


def _of(frames: Sequence[can.Message], db: cantools.database.can.Database, name: str) -> list[can.Message]:
    fid = db.get_message_by_name(name).frame_id
    return [f for f in frames if f.arbitration_id == fid]


def _others(frames: Sequence[can.Message], db: cantools.database.can.Database, name: str) -> list[bytes]:
    fid = db.get_message_by_name(name).frame_id
    return [bytes(f.data) for f in frames if f.arbitration_id != fid]


def _signal(
    frames: Sequence[can.Message], db: cantools.database.can.Database, name: str, signal: str
) -> tuple[np.ndarray, np.ndarray]:
    msgs = _of(frames, db, name)
    values = [db.decode_message(f.arbitration_id, f.data)[signal] for f in msgs]
    return np.array([f.timestamp for f in msgs]), np.array(values, dtype=float)


# --- the grammar ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("drop:RIG_PressuresA@2.0+0.05", Fault(FaultKind.DROP, "RIG_PressuresA", Window(2.0, 0.05))),
        ("drop:RIG_PressuresA@2.0", Fault(FaultKind.DROP, "RIG_PressuresA", Window(2.0, count=1))),
        ("drop:RIG_PressuresA@rate=0.01", Fault(FaultKind.DROP, "RIG_PressuresA", Window(rate=0.01))),
        ("drop:RIG_Speeds@1.0+2.0,rate=0.5", Fault(FaultKind.DROP, "RIG_Speeds", Window(1.0, 2.0, rate=0.5))),
        ("stuck:ps4_a@1.5+0.5", Fault(FaultKind.STUCK, "ps4_a", Window(1.5, 0.5))),
        ("stuck:ps4_a=0.2MPa@1.5", Fault(FaultKind.STUCK, "ps4_a", Window(1.5), 0.2e6)),
        ("offset:ps4_a=0.05MPa@1.0", Fault(FaultKind.OFFSET, "ps4_a", Window(1.0), 0.05e6)),
        ("offset:RIG_PressuresA.PS4=-50kPa@1.0", Fault(FaultKind.OFFSET, "ps4_a", Window(1.0), -0.05e6)),
        ("crc:RIG_Solenoid@1.2x3", Fault(FaultKind.CRC, "RIG_Solenoid", Window(1.2, count=3))),
        ("dlc:RIG_Speeds=6@3.0", Fault(FaultKind.DLC, "RIG_Speeds", Window(3.0, count=1), 6.0)),
        (
            "counter-freeze:RIG_PressuresB@2.0+0.02",
            Fault(FaultKind.COUNTER_FREEZE, "RIG_PressuresB", Window(2.0, 0.02)),
        ),
        (
            "counter-jump:RIG_PressuresB=+3@2.5",
            Fault(FaultKind.COUNTER_JUMP, "RIG_PressuresB", Window(2.5, count=1), 3.0),
        ),
        ("delay:RIG_Speeds=5ms@4.0+0.1", Fault(FaultKind.DELAY, "RIG_Speeds", Window(4.0, 0.1), 5e-3)),
        ("drift:ps4_b=0.1MPa/s@1.0+2.0", Fault(FaultKind.DRIFT, "ps4_b", Window(1.0, 2.0), 0.1e6)),
        ("spike:ps4_a=0.3MPa@1.25", Fault(FaultKind.SPIKE, "ps4_a", Window(1.25, None), 0.3e6)),
        (
            "spike:engine_speed=60rpm@1.25",
            Fault(FaultKind.SPIKE, "engine_speed", Window(1.25, None), 2.0 * np.pi),
        ),
        ("dropout:current_a@1.0+0.1", Fault(FaultKind.DROPOUT, "current_a", Window(1.0, 0.1))),
        ("offset:current_b=20mA@250ms", Fault(FaultKind.OFFSET, "current_b", Window(0.25), 0.02)),
    ],
)
def test_parses_each_kind(text: str, expected: Fault) -> None:
    fault = parse_fault(text)
    assert fault.kind is expected.kind and fault.target == expected.target
    assert fault.window == expected.window
    assert fault.value == pytest.approx(expected.value)
    assert str(fault) == text


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("dorp:RIG_Speeds@1", "unknown kind 'dorp'"),
        ("drop:RIG_Foo@1", "unknown message 'RIG_Foo'"),
        ("offset:ps5_a=0.05MPa@1", "unknown channel 'ps5_a'"),
        ("dropout:ps4_a@1", "a dropout acts on a solenoid current"),
        ("drop:RIG_Speeds@1.x", "bad time '1.x'"),
        ("drop:RIG_Speeds@-1", "bad start time '-1'"),
        ("drop:RIG_Speeds@1+0", "a duration must be positive"),
        ("drop:RIG_Speeds@1x0", "bad count '0'"),
        ("drop:RIG_Speeds", "expected KIND:TARGET[=VALUE]@WHEN"),
        ("drop:RIG_Speeds@", "no time after '@'"),
        ("drop:RIG_Speeds=3@1", "drop takes no value"),
        ("offset:ps4_a@1", "offset needs a value"),
        ("offset:ps4_a=0.05@1", "bad unit '(none)'"),
        ("offset:ps4_a=0.05A@1", "bad unit 'A'"),
        ("drift:ps4_a=0.05MPa@1", "a drift is a rate"),
        ("delay:RIG_Speeds=-5ms@1", "a delay must be positive"),
        ("dlc:RIG_Speeds=9@1", "a DLC is a whole number of bytes 0..8"),
        ("counter-jump:RIG_Speeds=32@1", "a jump by a multiple of 16"),
        ("counter-jump:RIG_Speeds=1.5@1", "a counter jump is a whole number"),
        ("drop:RIG_Speeds@rate=2", "a rate is a probability in (0, 1]"),
        ("drop:RIG_Speeds@1x3,rate=0.1", "xCOUNT and rate= exclude each other"),
        ("stuck:ps4_a@1x3", "xCOUNT counts frames"),
        ("offset:ps4_a=1MPa@rate=0.5", "rate= picks frames"),
    ],
)
def test_malformed_specifications_say_why_in_one_line(text: str, message: str) -> None:
    with pytest.raises(FaultError) as info:
        parse_fault(text)
    assert message in str(info.value)
    assert str(info.value).startswith(f"fault {text!r}: ") and "\n" not in str(info.value)


def test_a_dlc_fault_must_change_the_length() -> None:
    with pytest.raises(FaultError, match="own length"):
        FaultInjector(parse_faults(["dlc:RIG_Speeds=8@1"]), load_database())


def test_a_scenario_table_means_what_its_text_means() -> None:
    tables = [
        (
            {"kind": "drop", "target": "RIG_PressuresA", "start": 2.0, "duration": 0.05},
            "drop:RIG_PressuresA@2.0+0.05",
        ),
        ({"kind": "crc", "target": "RIG_Solenoid", "start": 1.2, "count": 3}, "crc:RIG_Solenoid@1.2x3"),
        ({"kind": "drop", "target": "RIG_Speeds", "rate": 0.01}, "drop:RIG_Speeds@rate=0.01"),
        (
            {"kind": "counter-jump", "target": "RIG_Speeds", "value": -2, "start": 1},
            "counter-jump:RIG_Speeds=-2@1",
        ),
        ({"kind": "dlc", "target": "RIG_Speeds", "value": 6, "start": 3}, "dlc:RIG_Speeds=6@3"),
        ({"kind": "offset", "target": "ps4_a", "value": "0.05MPa", "start": 1}, "offset:ps4_a=0.05MPa@1"),
    ]
    for table, text in tables:
        assert fault_from_table(table) == parse_fault(text)
    with pytest.raises(FaultError, match="unknown key"):
        fault_from_table({"kind": "drop", "target": "RIG_Speeds", "start": 1, "stop": 2})
    with pytest.raises(FaultError, match="start must be a number"):
        fault_from_table({"kind": "drop", "target": "RIG_Speeds", "start": "1"})


def test_scenario_carries_faults_as_data() -> None:
    text = STEP_TOML.read_text(encoding="utf-8")
    sc = parse_scenario(
        text + '\n[[faults]]\nkind = "drop"\ntarget = "RIG_Speeds"\nstart = 0.5\ncount = 2\n'
        '\n[[faults]]\nkind = "spike"\ntarget = "ps4_a"\nvalue = "0.3MPa"\nstart = 0.75\n',
        "inline.toml",
    )
    assert sc.faults == (parse_fault("drop:RIG_Speeds@0.5x2"), parse_fault("spike:ps4_a=0.3MPa@0.75"))
    with pytest.raises(ScenarioError, match=r"inline.toml: \[\[faults\]\] 1: fault 'dorp"):
        parse_scenario(
            text + '\n[[faults]]\nkind = "dorp"\ntarget = "RIG_Speeds"\nstart = 0.5\n', "inline.toml"
        )
    with pytest.raises(ScenarioError, match="starts after the scenario ends"):
        parse_scenario(
            text + '\n[[faults]]\nkind = "drop"\ntarget = "RIG_Speeds"\nstart = 99\n', "inline.toml"
        )


# --- frame faults: the log, and the gateway's counts ---------------------------------


@dataclass(frozen=True)
class FrameCase:
    """A frame fault, what it injects, and what the gateway must count for it."""

    spec: str
    injected: int
    crc_errors: int = 0
    counter_errors: int = 0
    timeouts: int = 0
    malformed: int = 0


# The gateway's defaults: a message times out 5 periods after its last accepted frame,
# and only a counter step of exactly 1 is accepted. A frame that is lost (dropped,
# failing its CRC, malformed) makes the next one's counter step by 2, rejected too.
FRAME_CASES = [
    FrameCase("drop:RIG_PressuresA@0.5", 1, counter_errors=1),
    FrameCase("drop:RIG_Speeds@0.5x2", 2, counter_errors=1),
    # 5 lost + 1 rejected: 7 ms since the last accepted frame.
    FrameCase("drop:RIG_PressuresA@0.5+0.005", 5, counter_errors=1, timeouts=1),
    # The counter steps by 17 = 1 (mod 16): only the timeout sees 16 lost frames.
    FrameCase("drop:RIG_Solenoid@0.5x16", 16, timeouts=1),
    FrameCase("crc:RIG_Solenoid@0.5x2", 2, crc_errors=2, counter_errors=1),
    FrameCase("dlc:RIG_Speeds=6@0.5", 1, counter_errors=1, malformed=1),
    FrameCase("dlc:RIG_PressuresA=0@0.5", 1, counter_errors=1, malformed=1),
    FrameCase("counter-freeze:RIG_PressuresB@0.5+0.003", 3, counter_errors=3),
    # 4 repeated counters: 5 ms without an accepted frame.
    FrameCase("counter-freeze:RIG_PressuresB@0.5+0.004", 4, counter_errors=4, timeouts=1),
    FrameCase("counter-jump:RIG_PressuresB=+3@0.5", 1, counter_errors=1),
    FrameCase("counter-jump:RIG_Speeds=-1@0.5x2", 2, counter_errors=2),
    FrameCase("delay:RIG_Speeds=5ms@0.5+0.1", 10),
]


def _selected(frames: Sequence[can.Message], fault: Fault) -> list[int]:
    w = fault.window
    assert w.duration is not None
    idx = [i for i, f in enumerate(frames) if w.start <= f.timestamp < w.start + w.duration]
    return idx[: w.count] if w.count is not None else idx


def _check_frame_fault(fault: Fault, before: list[can.Message], after: list[can.Message], did: int) -> None:
    """Everything of the message but what ``fault`` should change is as recorded without it."""
    hit = _selected(before, fault)
    assert hit
    kind = fault.kind
    if kind is FaultKind.DROP:
        assert [bytes(f.data) for f in after] == [bytes(f.data) for i, f in enumerate(before) if i not in hit]
        return
    assert len(after) == len(before)
    if kind is FaultKind.DELAY:
        assert fault.value is not None
        shift = np.array([f.timestamp for f in after]) - np.array([f.timestamp for f in before])
        assert np.allclose(shift[hit], fault.value, atol=2e-6)
        assert np.allclose(np.delete(shift, hit), 0.0, atol=2e-6)
        assert [bytes(f.data) for f in after] == [bytes(f.data) for f in before]
        return
    shift = 0
    for i, (b, a) in enumerate(zip(before, after, strict=True)):
        if kind is FaultKind.CRC:
            assert check_profile2_crc(bytes(a.data), did) is (i not in hit)
            flipped = int.from_bytes(a.data, "little") ^ int.from_bytes(b.data, "little")
            assert flipped == 0 if i not in hit else (flipped.bit_count() == 1 and flipped >= 1 << 12)
        elif kind is FaultKind.DLC:
            n = int(fault.value or 0)
            assert bytes(a.data) == (bytes(b.data)[:n] if i in hit else bytes(b.data))
            assert a.dlc == (n if i in hit else 8)
        else:
            if i in hit:
                shift += -1 if kind is FaultKind.COUNTER_FREEZE else int(fault.value or 0)
            # Re-sealed: a valid CRC over the wrong counter; the values untouched.
            assert check_profile2_crc(bytes(a.data), did)
            assert counter_of(a.data) == (counter_of(b.data) + shift) % 16
            assert (bytes(a.data)[2:], a.data[1] >> 4) == (bytes(b.data)[2:], b.data[1] >> 4)


@pytest.mark.parametrize("case", FRAME_CASES, ids=[c.spec for c in FRAME_CASES])
def test_frame_fault_changes_its_frames_and_the_gateway_counts_it(
    case: FrameCase,
    recorder: Callable[..., Recording],
    baseline: list[can.Message],
    db: cantools.database.can.Database,
) -> None:
    path, summary = recorder(case.spec)
    fault = parse_fault(case.spec)
    assert [(c.fault, c.count) for c in summary.faults] == [(fault, case.injected)]
    frames = _read(path)
    assert [f.timestamp for f in frames] == sorted(f.timestamp for f in frames)
    assert _others(frames, db, fault.target) == _others(baseline, db, fault.target)
    message = db.get_message_by_name(fault.target)
    _check_frame_fault(
        fault, _of(baseline, db, fault.target), _of(frames, db, fault.target), data_id(message)
    )
    counts = _gateway_counts(path)
    assert (counts.crc_errors, counts.counter_errors, counts.timeouts, counts.malformed) == (
        case.crc_errors,
        case.counter_errors,
        case.timeouts,
        case.malformed,
    )


def _bursts(indices: Sequence[int]) -> list[int]:
    """Lengths of the runs of consecutive indices."""
    return [len(list(g)) for _, g in itertools.groupby(enumerate(indices), lambda e: e[1] - e[0])]


def test_random_drops_follow_the_seed_and_the_gateway_sees_each_burst(
    recorder: Callable[..., Recording], baseline: list[can.Message], db: cantools.database.can.Database
) -> None:
    spec = "drop:RIG_PressuresA@rate=0.05"
    stamps = [f.timestamp for f in _of(baseline, db, "RIG_PressuresA")]

    def dropped(seed: int) -> list[int]:
        kept = {f.timestamp for f in _of(_read(recorder(spec, seed=seed)[0]), db, "RIG_PressuresA")}
        return [i for i, t in enumerate(stamps) if t not in kept]

    path, summary = recorder(spec, seed=3)
    lost = dropped(3)
    assert summary.faults[0].count == len(lost)
    assert 0.02 * len(stamps) < len(lost) < 0.1 * len(stamps)
    again = _record(path.with_name("again.log"), [spec], seed=3)
    assert path.with_name("again.log").read_bytes() == path.read_bytes() and again.faults == summary.faults
    assert dropped(4) != lost
    bursts = _bursts(lost)
    assert _gateway_counts(path).counter_errors == sum(1 for n in bursts if n % 16)


def test_random_crc_faults_are_each_one_crc_error(
    recorder: Callable[..., Recording], db: cantools.database.can.Database
) -> None:
    path, summary = recorder("crc:RIG_Solenoid@0.5,rate=0.02", seed=1)
    frames = _of(_read(path), db, "RIG_Solenoid")
    did = data_id(db.get_message_by_name("RIG_Solenoid"))
    bad = [i for i, f in enumerate(frames) if not check_profile2_crc(bytes(f.data), did)]
    assert summary.faults[0].count == len(bad) > 0
    assert all(frames[i].timestamp >= 0.5 for i in bad)
    counts = _gateway_counts(path)
    assert counts.crc_errors == len(bad)
    assert counts.counter_errors == sum(1 for n in _bursts(bad) if n % 16)


# --- sensor and command faults ---------------------------------------------------------


def _diff(
    recorder: Callable[..., Recording],
    baseline: list[can.Message],
    db: cantools.database.can.Database,
    spec: str,
    message: str,
    signal: str,
) -> tuple[np.ndarray, np.ndarray, RecordSummary]:
    """Times and faulted-minus-clean values of one signal; every other signal unchanged."""
    path, summary = recorder(spec)
    frames = _read(path)
    did = data_id(db.get_message_by_name(message))
    assert all(check_profile2_crc(bytes(f.data), did) for f in _of(frames, db, message))
    t, faulted = _signal(frames, db, message, signal)
    _, clean = _signal(baseline, db, message, signal)
    for other in db.get_message_by_name(message).signals:
        if other.name not in (signal, "CRC"):
            assert np.array_equal(
                _signal(frames, db, message, other.name)[1], _signal(baseline, db, message, other.name)[1]
            )
    if message != "RIG_Solenoid":
        assert _others(frames, db, message) == _others(baseline, db, message)
    return t, faulted - clean, summary


def test_offset_adds_from_its_start(recorder, baseline, db) -> None:  # type: ignore[no-untyped-def]
    t, d, summary = _diff(recorder, baseline, db, "offset:ps4_a=0.05MPa@0.5", "RIG_PressuresA", "PS4")
    assert np.allclose(d[t >= 0.5], 0.05) and np.all(d[t < 0.5] == 0)
    assert summary.faults[0].count == round((DURATION - 0.5) / TICK)


def test_drift_grows_over_its_window_and_then_ends(recorder, baseline, db) -> None:  # type: ignore[no-untyped-def]
    t, d, _ = _diff(recorder, baseline, db, "drift:ps4_b=0.1MPa/s@0.5+0.5", "RIG_PressuresB", "PS4")
    inside = (t >= 0.5) & (t < 1.0)
    # Tick time is the frame time less its slot on the bus; one DBC step of rounding.
    assert np.allclose(d[inside], 0.1 * (np.floor(t[inside] / TICK) * TICK - 0.5), atol=5.1e-4)
    assert np.all(d[~inside] == 0) and d[inside].max() > 0.049


def test_stuck_holds_the_last_value_through_a_transient(recorder, baseline, db) -> None:  # type: ignore[no-untyped-def]
    path, _ = recorder("stuck:ps4_a@1.05+0.1")
    t, stuck = _signal(_read(path), db, "RIG_PressuresA", "PS4")
    _, clean = _signal(baseline, db, "RIG_PressuresA", "PS4")
    inside = (t >= 1.05) & (t < 1.15)
    before = np.flatnonzero(inside)[0] - 1
    assert np.all(stuck[inside] == clean[before]) and np.ptp(clean[inside]) > 0.01
    assert np.array_equal(stuck[~inside], clean[~inside])


def test_spike_is_one_sample_of_its_message(recorder, baseline, db) -> None:  # type: ignore[no-untyped-def]
    t, d, _ = _diff(recorder, baseline, db, "spike:ps4_a=0.3MPa@0.75", "RIG_PressuresA", "PS4")
    assert np.count_nonzero(d) == 1 and d[np.flatnonzero(d)[0]] == pytest.approx(0.3)
    assert 0.75 < t[np.flatnonzero(d)[0]] < 0.751
    # Without a duration a spike lasts one period of its message: 10 ms for the speeds.
    t, d, summary = _diff(
        recorder, baseline, db, "spike:engine_speed=100rpm@0.755", "RIG_Speeds", "EngineSpeed"
    )
    assert np.count_nonzero(d) == 1 and d[np.flatnonzero(d)[0]] == pytest.approx(100.0, abs=0.25)
    assert 0.76 < t[np.flatnonzero(d)[0]] < 0.761 and summary.faults[0].count == 10


def test_dropout_cuts_the_current_in_the_physics(recorder, baseline, db) -> None:  # type: ignore[no-untyped-def]
    path, summary = recorder("dropout:current_a@1.2+0.1")
    frames = _read(path)
    t, current = _signal(frames, db, "RIG_Solenoid", "CurrentA")
    _, clean_current = _signal(baseline, db, "RIG_Solenoid", "CurrentA")
    inside = (t >= 1.2) & (t < 1.3)
    # The coil's current falls behind the driver's dead time and its L/R lag (1.5 ms and
    # 2 ms at 40 degC): within 10 ms it is below 10 mA.
    settled = (t >= 1.21) & (t < 1.3)
    assert np.all(np.abs(current[settled]) < 0.01) and np.all(clean_current[inside] > 0.29)
    assert np.array_equal(current[t < 1.2], clean_current[t < 1.2])
    # Not a sensor fault: the valve lost its command, so the clutch pressure fell.
    tp, ps3 = _signal(frames, db, "RIG_PressuresA", "PS3")
    _, clean_ps3 = _signal(baseline, db, "RIG_PressuresA", "PS3")
    at_end = np.flatnonzero(tp < 1.3)[-1]
    assert clean_ps3[at_end] - ps3[at_end] > 0.5
    assert summary.faults[0].count == 100


def test_sensor_faults_pass_the_gateway_checks(recorder) -> None:  # type: ignore[no-untyped-def]
    path, summary = recorder(
        "offset:ps4_a=0.05MPa@0.5",
        "drift:ps4_b=0.1MPa/s@0.5+0.5",
        "stuck:turbine_speed@0.6+0.2",
        "spike:current_b=0.5A@0.7",
        "dropout:current_a@1.2+0.1",
    )
    assert all(c.count > 0 for c in summary.faults)
    assert _gateway_counts(path) == InputCounts()


# --- the same faults in the live loop --------------------------------------------------


def _frames_as_live(specs: Sequence[str], n_ticks: int) -> list[can.Message]:
    """Frames of ``n_ticks`` single ticks passed through the injector as ``broadcast`` does."""
    db = load_database()
    faults = FaultInjector(parse_faults(specs), db, seed=7)
    rig = Rig(load_scenario("step"), load_parameter_sets(), seed=7, faults=faults)
    framer = RigFramer(db)
    out: list[can.Message] = []
    for _ in range(n_ticks):
        block = rig.run(1)
        msgs = framer.frames(block.ticks, block.measured, block.times)
        out += faults.on_frames(msgs, origin=0.0, horizon=float(block.times[-1]) + TICK)
    return out


def test_tick_by_tick_injection_matches_the_recording(tmp_path: Path) -> None:
    specs = [
        "drop:RIG_PressuresA@0.05,rate=0.1",
        "crc:RIG_Solenoid@0.1x2",
        "delay:RIG_Speeds=5ms@0.1+0.1",
        "counter-jump:RIG_PressuresB=+5@0.2",
        "stuck:ps4_a@0.15+0.05",
    ]
    live = _frames_as_live(specs, 300)
    summary = _record(tmp_path / "r.log", specs, seed=7, duration=0.3)
    recorded = _read(tmp_path / "r.log")
    assert [(f.arbitration_id, bytes(f.data)) for f in live] == [
        (f.arbitration_id, bytes(f.data)) for f in recorded
    ]
    assert np.allclose([f.timestamp for f in live], [f.timestamp for f in recorded], atol=2e-6)
    assert summary.frames == len(live)


def test_broadcast_sends_the_faulted_frames() -> None:
    db = load_database()
    tx = can.Bus(interface="virtual", channel="faults-test")
    rx = can.Bus(interface="virtual", channel="faults-test")
    try:
        faults = FaultInjector(parse_faults(["crc:RIG_Solenoid@0.05x2", "drop:RIG_Speeds@0.02"]), db)
        rig = Rig(load_scenario("step"), load_parameter_sets(), faults=faults)
        summary = broadcast(rig, RigFramer(db), tx, 0.1, faults=faults)
        received = []
        while (msg := rx.recv(timeout=0)) is not None:
            received.append(msg)
    finally:
        tx.shutdown()
        rx.shutdown()
    did = data_id(db.get_message_by_name("RIG_Solenoid"))
    bad = sum(not check_profile2_crc(bytes(f.data), did) for f in _of(received, db, "RIG_Solenoid"))
    # The framer's counters start at 0, so the -1 before the first frame shows a drop of
    # the first speed frame framed: on a loaded machine the loop may skip every tick
    # before 0.02 s, and the dropped frame is then the first one.
    speeds = [-1, *(counter_of(f.data) for f in _of(received, db, "RIG_Speeds"))]
    crc, drop = summary.faults
    # Skipped ticks are never framed: they leave the counters continuous and cannot be
    # faulted, so what arrived is exactly what was injected, however the loop ran.
    assert bad == crc.count and (crc.count == 2 or summary.skipped_ticks > 0)
    assert sum((b - a) % 16 == 2 for a, b in itertools.pairwise(speeds)) == drop.count
    assert all((b - a) % 16 in (1, 2) for a, b in itertools.pairwise(speeds))
    assert summary.frames_sent == len(received)


# --- the command line -----------------------------------------------------------------


def test_cli_reports_every_fault(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scenario = tmp_path / "faulty.toml"
    scenario.write_text(
        STEP_TOML.read_text(encoding="utf-8")
        + '\n[[faults]]\nkind = "drop"\ntarget = "RIG_Speeds"\nstart = 0.05\ncount = 2\n',
        encoding="utf-8",
    )
    out = tmp_path / "f.log"
    argv = ["record", "--scenario", str(scenario), "--duration", "0.2", "--out", str(out)]
    assert main([*argv, "--fault", "crc:RIG_Solenoid@0.1x3", "--fault", "offset:ps4_a=0.05MPa@0.1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1:] == [
        "fault drop:RIG_Speeds@0.05x2: 2 frames",
        "fault crc:RIG_Solenoid@0.1x3: 3 frames",
        "fault offset:ps4_a=0.05MPa@0.1: 100 ticks",
    ]
    assert len(_read(out)) == 3 * 200 + 20 - 2


@pytest.mark.parametrize(
    ("fault", "message"),
    [
        ("offset:ps4_a=0.05@0.1", "bad unit"),
        ("drop:RIG_Speeds@0.5", "starts at or after the end of the run"),
    ],
)
def test_cli_bad_fault_is_one_error_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], fault: str, message: str
) -> None:
    argv = ["record", "--scenario", "step", "--duration", "0.2", "--out", str(tmp_path / "x.log")]
    assert main([*argv, "--fault", fault]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: fault ") and message in err[0]
    assert not (tmp_path / "x.log").exists()


def test_cli_help_documents_the_grammar(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["record", "--help"])
    out = capsys.readouterr().out
    assert "KIND:TARGET[=VALUE]@WHEN" in out and "counter-freeze" in out and "dropout:current_a" in out
