"""The gateway daemon on a real SocketCAN vcan0, with the rig emulator and the standard tools
as separate processes (see conftest.py for where this runs).

One plant and one gateway run through the whole module, as on a rig bench. The
module-scoped fixtures are the steps of that one session, each starting after the one it
depends on: live traffic captured, the plant stopped, the link taken down and up, a flood
of unrelated frames, a recorded log played back with a bad-CRC and a short frame,
SIGTERM. Each step keeps what it saw; the tests judge it. A test selected alone still
runs the steps before the one it needs. The plant is stopped right after the live capture
because it keeps one of the guest's two CPUs busy (it simulates the ticks it skips): the
tools run on that capture (cantools, the replay) then have both.

The guest that runs these on hosts without CAN is software-emulated (QEMU TCG), 15-40x
slower than the host. Choices made for it:

* The gateway runs ``--estimator valve --rate 100`` on both clutches. The valve model is
  plain Python: the ``model`` and ``ukf`` estimators are numba-compiled, which costs
  40-60 s per process on a cold cache in the guest, and the UKF cannot keep 1 kHz there.
  100 Hz is the valve model's own rate (Gao et al. discretise at it), and a 10 ms tick is
  what the emulated guest keeps most of the time.
* The plant cannot keep its 1 ms tick there (it sends one tick in a hundred or fewer and
  skips the rest, by design), so the gateway's inputs time out between the plant's ticks and most
  of its estimates go out ``invalid``, the others ``ok`` or ``degraded``: nothing here
  expects ``ok``.
* Assertions are about behaviour: counts in wide bands, medians, counters, CRCs, states.
  Every wait polls for what it waits for, with a deadline far beyond what it needs; none
  is a timing assertion.
"""

from __future__ import annotations

import itertools
import math
import os
import re
import shutil
import signal
import subprocess
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cantools
import numpy as np
import pytest

from clutch_gateway.dbc import load_database
from clutch_gateway.dbc.e2e import COUNTER_MODULO, counter_of, crc_ok, data_id, profile2_crc

from .conftest import unavailable

CHANNEL = "vcan0"
DBC = Path(__file__).resolve().parents[2] / "dbc" / "clutch_rig.dbc"
#: See the module docstring: cheap enough for the emulated guest.
ESTIMATOR = "valve"
RATE_HZ = 100
#: Generous guard for one command or one wait: imports alone take ~10 s in the guest.
PROCESS_TIMEOUT = 480
#: Longest wait for a daemon's frames once it runs (the guest can stall for seconds).
WAIT = 90.0
#: Plant time the live capture covers: the step scenario's current is 0.3 A on clutch A
#: over [1, 2) s, so 3 s holds the step up and down.
LIVE_PLANT_TIME = 3.2
#: The plant runs until the test stops it (SIGTERM), far longer than the module needs.
PLANT_DURATION = 900

_DB = load_database()
MSG = {m.name: m for m in _DB.messages}
RIG_IDS = {MSG[n].frame_id for n in ("RIG_Solenoid", "RIG_PressuresA", "RIG_PressuresB", "RIG_Speeds")}
EST_A, EST_B, STATUS = (MSG[n].frame_id for n in ("TCU_EstimateA", "TCU_EstimateB", "TCU_GatewayStatus"))
TCU_IDS = {EST_A, EST_B, STATUS}
SOLENOID, PRESSURES_A = MSG["RIG_Solenoid"].frame_id, MSG["RIG_PressuresA"].frame_id
#: candump filters: the gateway's frames (0x200-0x21F), the flood's ID.
TCU_FILTER = ",200:7E0"
FLOOD_ID = 0x7FF
FLOOD_FILTER = ",7FF:7FF"
#: Estimate ``Status`` and gateway ``State`` values (the DBC's value tables).
OK, DEGRADED, INVALID = 1, 2, 3
STATE_DEGRADED, STATE_STOPPING = 2, 3
#: Clutch A's estimate on the step's plateau (0.3 A): about 1.2 MPa (the line pressure).
PLATEAU_MPA = 0.6

_LINE = re.compile(r"^\((?P<ts>\d+\.\d+)\) \S+ (?P<id>[0-9A-F]{3,8})#(?P<data>[0-9A-F]*)(?:\s+[RT])?$")
_GW_SUMMARY = re.compile(
    r"ran (\d+) ticks, skipped (\d+) \(overruns\); received (\d+) frames, sent (\d+); "
    r"send errors (\d+), receive errors (\d+), kernel drops (\d+);"
)
_GW_COUNTS = re.compile(
    r"crc errors (\d+), counter errors (\d+), timeouts (\d+), malformed (\d+); unknown (\d+)"
)
_PLANT_SUMMARY = re.compile(r"sent (\d+) frames in \d+ ticks; skipped ticks \d+; send errors (\d+)")
_REPLAYED = re.compile(r"replayed .*: [\d.]+ s of log, (\d+) frames, (\d+) ticks, (\d+) gateway frames")


@dataclass(frozen=True)
class Frame:
    timestamp: float
    can_id: int
    data: bytes

    def decode(self) -> dict[str, Any]:
        values = _DB.get_message_by_frame_id(self.can_id).decode(self.data, decode_choices=False)
        assert isinstance(values, dict)
        return values


def parse(text: str, *, strict: bool = True) -> list[Frame]:
    """Frames of candump ``-L`` (or python-can candump-format) text. ``strict``: every line
    must be one; otherwise other lines (candump's drop reports) and a last line still being
    written are left out."""
    if not strict:
        text = text[: text.rfind("\n") + 1]
    frames = []
    for line in text.splitlines():
        m = _LINE.match(line)
        if m is None:
            assert not strict, f"not a candump -L line: {line!r}"
            continue
        frames.append(Frame(float(m["ts"]), int(m["id"], 16), bytes.fromhex(m["data"])))
    return frames


_followed: dict[Path, tuple[int, list[Frame]]] = {}


def captured(dump: Any) -> list[Frame]:
    """What a running capture holds so far (its complete lines). Read on from where the last
    call stopped: parsing a growing capture afresh on every poll would take the emulated
    guest most of a CPU, which the plant needs."""
    pos, frames = _followed.get(dump.path, (0, []))
    with dump.path.open("rb") as file:
        file.seek(pos)
        chunk = file.read()
    end = chunk.rfind(b"\n") + 1
    frames.extend(parse(chunk[:end].decode(), strict=False))
    _followed[dump.path] = (pos + end, frames)
    return frames


def of(frames: list[Frame], *ids: int) -> list[Frame]:
    return [f for f in frames if f.can_id in ids]


def wait_for(condition: Callable[[], bool], timeout: float = WAIT) -> bool:
    """Poll ``condition`` until it holds or ``timeout`` s pass; whether it held."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.25)
    return True


_STARTED = time.monotonic()


def note(step: str) -> None:
    """Print where the session is, for the report of a run (the guest's timing varies)."""
    print(f"[{time.monotonic() - _STARTED:6.1f} s] {step}")


def run(args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(args, env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True,
                          timeout=PROCESS_TIMEOUT, check=False)


class Daemon:
    """A long-running command with its stdout and stderr in files (readable while it runs)."""

    def __init__(self, name: str, args: list[str], env: dict[str, str], folder: Path) -> None:
        self.name = name
        self.out = folder / f"{name}.out"
        self.err = folder / f"{name}.err"
        with self.out.open("w") as out, self.err.open("w") as err:
            self.proc = subprocess.Popen(args, env=env, stdin=subprocess.DEVNULL, stdout=out, stderr=err,
                                         text=True)

    def stdout(self) -> str:
        return self.out.read_text()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def report(self) -> str:
        """Its output so far, for a failure message."""
        return f"{self.name} stdout:\n{self.stdout()}\n{self.name} stderr:\n{self.err.read_text()[-3000:]}"

    def stop(self) -> int | None:
        """SIGTERM and wait; its exit status, or None if it had to be killed."""
        if self.alive():
            self.proc.send_signal(signal.SIGTERM)
            try:
                return self.proc.wait(timeout=PROCESS_TIMEOUT)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
                return None
        return self.proc.returncode


@dataclass
class Bench:
    gateway: Daemon
    plant: Daemon
    recorder: Daemon
    #: The log the recorder writes for the playback step.
    step_log: Path
    #: Capture of everything from the plant's start until it has stopped.
    live: Any
    folder: Path


@pytest.fixture(scope="module")
def bench(start_candump, tools, tool_env, tmp_path_factory: pytest.TempPathFactory  # type: ignore[no-untyped-def]
          ) -> Iterator[Bench]:
    global _STARTED
    _STARTED = time.monotonic()
    folder = tmp_path_factory.mktemp("bench")
    gateway = Daemon("gateway", [tools.clutch_gateway, "run", "--interface", "socketcan",
                                 "--channel", CHANNEL, "--estimator", ESTIMATOR, "--rate", str(RATE_HZ)],
                     tool_env, folder)
    # The log for the playback step, recorded on the other CPU while the gateway starts.
    step_log = folder / "step.log"
    recorder = Daemon("record", [tools.clutch_plant, "record", "--scenario", "step", "--duration", "1",
                                 "--channel", CHANNEL, "--out", str(step_log)], tool_env, folder)
    daemons = [gateway, recorder]
    try:
        # The plant starts once the gateway runs, so that the gateway sees the whole step.
        started = wait_for(lambda: not gateway.alive() or "gateway on " in gateway.stdout(), PROCESS_TIMEOUT)
        assert started and gateway.alive(), f"the gateway did not start\n{gateway.report()}"
        note("gateway running")
        plant = Daemon("plant", [tools.clutch_plant, "run", "--interface", "socketcan", "--channel", CHANNEL,
                                 "--scenario", "step", "--duration", str(PLANT_DURATION)], tool_env, folder)
        daemons.append(plant)
        # The capture starts with the plant's broadcast (the step comes 1 s into it): the
        # gateway's frames from its start up to then would only make cantools' work longer.
        started = wait_for(lambda: not plant.alive() or "broadcasting " in plant.stdout(), PROCESS_TIMEOUT)
        assert started and plant.alive(), f"the plant did not start\n{plant.report()}"
        live = start_candump("live")
        note("plant broadcasting")
        yield Bench(gateway, plant, recorder, step_log, live, folder)
    finally:
        for daemon in daemons:
            daemon.stop()


@dataclass(frozen=True)
class LiveCapture:
    path: Path
    frames: list[Frame]


@pytest.fixture(scope="module")
def live_capture(bench: Bench) -> LiveCapture:
    """Step 1: the plant's step scenario and the gateway's answers, all of it in one capture
    (the capture so far, copied: it goes on for the next step)."""

    def plant_time() -> float:
        rig = of(captured(bench.live), *RIG_IDS)
        return rig[-1].timestamp - rig[0].timestamp if rig else 0.0

    done = wait_for(lambda: not bench.plant.alive() or plant_time() >= LIVE_PLANT_TIME, PROCESS_TIMEOUT)
    assert done and bench.plant.alive(), f"the plant did not run\n{bench.plant.report()}"
    text = bench.live.path.read_text()
    path = bench.folder / "live.log"
    path.write_text(text[: text.rfind("\n") + 1])
    note("live capture taken")
    return LiveCapture(path, parse(path.read_text()))


@dataclass(frozen=True)
class PlantStop:
    status: int | None
    stdout: str
    last_rig: float
    frames: tuple[Frame, ...]


#: Gateway time after the plant's last frame by which its inputs have all timed out
#: (RIG_Speeds, the slowest, after 5 x 10 ms), with room for a late tick in the guest.
SETTLED = 1.0


@pytest.fixture(scope="module")
def plant_stopped(bench: Bench, live_capture: LiveCapture) -> PlantStop:
    """Step 2: SIGTERM to the plant; the gateway goes on without inputs. In the live capture,
    still running: in the guest the plant may have sent its last frame seconds ago."""
    status = bench.plant.stop()

    def after_stop() -> list[Frame]:
        frames = captured(bench.live)
        rig = of(frames, *RIG_IDS)
        last = rig[-1].timestamp if rig else -math.inf
        return [f for f in of(frames, STATUS) if f.timestamp > last + SETTLED]

    wait_for(lambda: not bench.gateway.alive() or len(after_stop()) >= 3)
    bench.live.stop()
    frames = parse(bench.live.path.read_text())
    rig = of(frames, *RIG_IDS)
    note("plant stopped")
    return PlantStop(status, bench.plant.stdout(), rig[-1].timestamp if rig else math.nan, tuple(frames))


class Tool:
    """A command started now and judged later."""

    def __init__(self, args: list[str], env: dict[str, str], stdin: Path | None = None) -> None:
        self.args = args
        with (stdin or Path(os.devnull)).open() as source:
            self.proc = subprocess.Popen(args, env=env, stdin=source, stdout=subprocess.PIPE,
                                         stderr=subprocess.PIPE, text=True)

    def result(self) -> subprocess.CompletedProcess[str]:
        try:
            out, err = self.proc.communicate(timeout=PROCESS_TIMEOUT)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, err = self.proc.communicate()
        return subprocess.CompletedProcess(self.args, self.proc.returncode, out, err)


@dataclass(frozen=True)
class Analyses:
    decode: Tool
    replay: Tool
    rig_lines: int
    replay_out: Path


@pytest.fixture(scope="module")
def analyses(live_capture: LiveCapture, plant_stopped: PlantStop, tools, tool_env  # type: ignore[no-untyped-def]
             ) -> Iterator[Analyses]:
    """``cantools decode`` and ``clutch-gateway replay`` of the live capture, for tests 1 and 2.

    Started together once the plant has stopped (it keeps a CPU busy in the guest): each
    takes 30-40 s in the guest, mostly imports, and side by side they take one CPU each."""
    # The rig's frames alone for the replay: its output then holds only its own TCU frames.
    rig_lines = [line for line, f in zip(live_capture.path.read_text().splitlines(), live_capture.frames,
                                         strict=True) if f.can_id in RIG_IDS]
    rig_log = live_capture.path.with_name("rig.log")
    rig_log.write_text("\n".join(rig_lines) + "\n")
    out = live_capture.path.with_name("replayed.log")
    started = Analyses(
        Tool([tools.cantools, "decode", "--single-line", str(DBC)], tool_env, stdin=live_capture.path),
        Tool([tools.clutch_gateway, "replay", str(rig_log), "--estimator", ESTIMATOR, "--rate", str(RATE_HZ),
              "--out", str(out)], tool_env),
        len(rig_lines), out)
    yield started
    for tool in (started.decode, started.replay):
        if tool.proc.poll() is None:
            tool.proc.kill()
        tool.proc.communicate()


def test_live_gateway_answers_the_plant_with_valid_frames(live_capture: LiveCapture, analyses: Analyses,
                                                          db: cantools.database.can.Database) -> None:
    frames = live_capture.frames
    est_a, est_b, status = of(frames, EST_A), of(frames, EST_B), of(frames, STATUS)
    ticks = of(frames, SOLENOID)
    print(f"live capture: {len(frames)} frames, {len(ticks)} plant ticks, "
          f"{len(est_a)} + {len(est_b)} estimates, {len(status)} status frames")
    print("plant ticks (s, A):",
          [(round(f.timestamp - ticks[0].timestamp, 2), round(f.decode()["CurrentA"], 2)) for f in ticks])
    assert len(est_a) >= 20 and len(est_b) >= 20 and len(status) >= 3

    # Every captured line, plant's and gateway's, decodes with the contract.
    decoded = analyses.decode.result()
    assert decoded.returncode == 0, decoded.stderr
    lines = decoded.stdout.splitlines()
    assert len(lines) == len(frames)
    names = {m.name for m in db.messages}
    for line in lines:
        m = re.search(r" :: (\w+)\(", line)
        assert m and m[1] in names, f"cantools could not decode: {line}"

    # The E2E protection of every frame: a valid CRC, and counters that run on without a
    # gap (both senders send every frame they seal).
    for frame_id in RIG_IDS | TCU_IDS:
        mine = of(frames, frame_id)
        did = data_id(db.get_message_by_frame_id(frame_id))
        assert all(crc_ok(f.data, did) for f in mine), hex(frame_id)
        steps = {(counter_of(b.data) - counter_of(a.data)) % COUNTER_MODULO
                 for a, b in itertools.pairwise(mine)}
        assert steps <= {1}, f"{frame_id:#x}: counter steps {steps}"

    # The status frame goes out once per 100 ms slot of the gateway's schedule (one frame
    # for the slots a late tick missed), the estimates on every tick: at most 10 of them per
    # status frame at 100 Hz. By the capture's clock, the median gap is about 100 ms: the
    # band is wide, the guest's scheduling is not the gateway's.
    assert len(est_a) <= (RATE_HZ // 10) * (len(status) + 1)
    gaps = np.diff([f.timestamp for f in status])
    assert 0.05 <= float(np.median(gaps)) <= 0.5, gaps

    # What the estimates carry: the valve model on both clutches, a status for each, and
    # clutch A's step seen (the plateau at 0.3 A) in the estimates that are not invalid.
    values_a = [f.decode() for f in est_a]
    values_b = [f.decode() for f in est_b]
    assert {v["Source"] for v in values_a + values_b} == {2}  # valve
    valid_a = [v["ClutchPressure"] for v in values_a if v["Status"] in (OK, DEGRADED)]
    assert valid_a and max(valid_a) >= PLATEAU_MPA, valid_a
    assert min(valid_a) <= 0.1, valid_a  # and before or after it, the open clutch
    assert [f.decode()["State"] for f in status][-1] in (1, STATE_DEGRADED)  # running or degraded


#: How far an estimate may be from the rig's PS3, MPa: the gateway issue's maximum error,
#: applied here to the median (see the test).
TRACKING_MPA = 0.1


def test_live_estimates_track_the_rigs_clutch_pressure(live_capture: LiveCapture) -> None:
    # Each estimate that carries a value, against the last PS3 the capture holds before it.
    # In the guest the plant sends one tick in a hundred or fewer, so that PS3 may be tens
    # of ms old while the pressure moves: the bound is on the median over the capture and
    # over clutch A's plateau, the instants the pressure holds still, not on the maximum.
    frames = live_capture.frames
    for est_id, name in ((EST_A, "RIG_PressuresA"), (EST_B, "RIG_PressuresB")):
        truth = [(f.timestamp, f.decode()["PS3"]) for f in of(frames, MSG[name].frame_id)]
        times = np.array([t for t, _ in truth])
        pairs = []
        for t, estimate in _estimates(frames, est_id):
            k = int(np.searchsorted(times, t, side="right")) - 1
            if k >= 0:
                pairs.append((truth[k][1], estimate))
        # The guest's plant sends 20-40 ticks over the capture: a value follows each.
        assert len(pairs) >= 5, f"{name}: {len(pairs)} estimates with a value after a PS3"
        errors = np.array([abs(e - ps3) for ps3, e in pairs])
        print(f"{name}: {len(pairs)} estimates, |estimate - PS3| median {np.median(errors):.3f} MPa, "
              f"p90 {np.percentile(errors, 90):.3f} MPa, max {errors.max():.3f} MPa")
        assert float(np.median(errors)) <= TRACKING_MPA, pairs
        if est_id == EST_A:
            plateau = [abs(e - ps3) for ps3, e in pairs if ps3 >= PLATEAU_MPA]
            assert plateau, pairs
            assert float(np.median(plateau)) <= TRACKING_MPA, pairs


def _estimates(frames: list[Frame], frame_id: int) -> list[tuple[float, float]]:
    """(time, MPa) of the estimates that carry a value (status ok or degraded)."""
    out = []
    for f in of(frames, frame_id):
        v = f.decode()
        if v["Status"] in (OK, DEGRADED):
            out.append((f.timestamp, v["ClutchPressure"]))
    return out


def test_replay_of_the_live_capture_reproduces_the_live_estimates(live_capture: LiveCapture,
                                                                   analyses: Analyses) -> None:
    # The same estimator and rate as the live gateway, over the rig's frames of the capture.
    replay = analyses.replay.result()
    assert replay.returncode == 0, replay.stderr
    print(replay.stdout)
    m = _REPLAYED.search(replay.stdout)
    assert m, replay.stdout
    frames_in, ticks, frames_out = map(int, m.groups())
    assert frames_in == analyses.rig_lines and ticks > 0 and frames_out > 0, replay.stdout
    assert "crc errors 0, counter errors 0" in replay.stdout, replay.stdout
    replayed = [f for f in parse(analyses.replay_out.read_text()) if f.can_id in TCU_IDS]

    # Pair each of the plant's ticks (its RIG_Solenoid frame, the valve model's only input)
    # with the first estimate carrying a value that each gateway made from it: the first
    # before the plant's next tick. The live gateway ran on its own 10 ms grid, the replay
    # on the log's: they differ by the phase of that grid (up to one tick, 10 ms, more after
    # a live overrun), in the step the model integrates. tau_v is 17 ms, so near a current
    # step a pair may differ by most of the step for a tick; everywhere else the two agree.
    # In the emulated guest the plant's ticks are 20-500 ms apart (3-10 a second, fewer as
    # it falls behind) and the model settles between them, so the pairs agree nearly
    # everywhere (to the last bit, in the runs so far). Hence: the median difference over all
    # pairs, and over the pairs on the step's plateau (at least one: the guest's plant sends
    # a few ticks in that second), within 0.02 MPa, under 2 % of the 1.2 MPa plateau and
    # below the 0.025 MPa std the valve model reports for itself.
    ticks_at = [f.timestamp for f in of(live_capture.frames, SOLENOID)]
    bounds = [*ticks_at[1:], math.inf]
    for clutch, frame_id in (("A", EST_A), ("B", EST_B)):
        live_est = _estimates(live_capture.frames, frame_id)
        replay_est = _estimates(replayed, frame_id)
        pairs = []
        for start, end in zip(ticks_at, bounds, strict=True):
            lv = next((p for t, p in live_est if start <= t < end), None)
            rp = next((p for t, p in replay_est if start <= t < end), None)
            if lv is not None and rp is not None:
                pairs.append((lv, rp))
        assert len(pairs) >= 5, f"clutch {clutch}: only {len(pairs)} ticks estimated by both"
        diff = np.abs(np.subtract(*np.transpose(pairs)))
        plateau = [abs(lv - rp) for lv, rp in pairs if lv >= PLATEAU_MPA]
        print(f"clutch {clutch}: {len(pairs)} pairs, median |live - replay| {np.median(diff):.4f} MPa, "
              f"max {diff.max():.4f} MPa; {len(plateau)} on the plateau")
        assert float(np.median(diff)) <= 0.02, (clutch, pairs)
        if clutch == "A":
            assert plateau, pairs
            assert float(np.median(plateau)) <= 0.02, pairs


def test_stopped_plant_times_out_the_inputs_and_invalidates_the_estimates(plant_stopped: PlantStop,
                                                                           bench: Bench) -> None:
    assert plant_stopped.status == 0, bench.plant.report()
    summary = _PLANT_SUMMARY.search(plant_stopped.stdout)
    assert summary and int(summary[1]) > 0, plant_stopped.stdout
    frames = list(plant_stopped.frames)
    last = plant_stopped.last_rig
    assert not math.isnan(last), "no plant frames before the stop"
    before = [f.decode() for f in of(frames, STATUS) if f.timestamp < last]
    settled = [f.decode() for f in of(frames, STATUS) if f.timestamp > last + SETTLED]
    assert before and len(settled) >= 3, frames
    # Each input times out once after its last frame, and is counted once per silence:
    # the count rose from before the stop and then stays put.
    print(f"timeouts before the stop {before[-1]['Timeouts']}, after {[v['Timeouts'] for v in settled]}")
    timeouts = {v["Timeouts"] for v in settled}
    assert len(timeouts) == 1 and timeouts.pop() > before[-1]["Timeouts"], (before, settled)
    assert {v["State"] for v in settled} == {STATE_DEGRADED}, settled
    # Without inputs no estimate carries a value: invalid, zero, the largest std.
    for frame_id in (EST_A, EST_B):
        late = [f.decode() for f in of(frames, frame_id) if f.timestamp > last + SETTLED]
        assert late, frame_id
        assert {v["Status"] for v in late} == {INVALID}, late
        assert all(abs(v["ClutchPressure"]) < 1e-6 and v["ClutchPressureStd"] > 6.5 for v in late), late


@dataclass(frozen=True)
class Outage:
    skipped: str | None = None
    down_for: float = 0.0
    reports: tuple[str, ...] = ()
    alive_after: bool = False
    frames_after: tuple[Frame, ...] = ()


@pytest.fixture(scope="module")
def link_outage(bench: Bench, plant_stopped: PlantStop, start_candump) -> Iterator[Outage]:  # type: ignore[no-untyped-def]
    """Step 3: ``ip link set vcan0 down`` for a second or two, then up, under the running gateway."""
    ip = shutil.which("ip")
    if ip is None or os.geteuid() != 0:
        yield Outage(skipped="taking vcan0 down needs `ip` and root (the guest has both)")
        return
    before = len(bench.gateway.stdout())
    down = subprocess.run([ip, "link", "set", CHANNEL, "down"], capture_output=True, text=True, check=False)
    assert down.returncode == 0, down.stderr
    went_down = time.monotonic()
    try:
        # The gateway's next sends fail; it reports that on stdout, at most once a second.
        # Long enough down for a second report.
        wait_for(lambda: "send failed" in bench.gateway.stdout()[before:] or not bench.gateway.alive())
        time.sleep(1.5)
    finally:
        up = subprocess.run([ip, "link", "set", CHANNEL, "up"], capture_output=True, text=True, check=False)
        down_for = time.monotonic() - went_down
    assert up.returncode == 0, up.stderr
    reports = tuple(line for line in bench.gateway.stdout()[before:].splitlines() if "failed" in line)
    after = start_candump("after-up", TCU_FILTER)
    wait_for(lambda: not bench.gateway.alive() or len(of(captured(after), STATUS)) >= 3)
    after.stop()
    note("link down and up")
    yield Outage(None, down_for, reports, bench.gateway.alive(), tuple(parse(after.path.read_text())))


def test_gateway_survives_the_link_going_down_and_up(link_outage: Outage, bench: Bench) -> None:
    if link_outage.skipped:
        unavailable(link_outage.skipped)  # a failure where CI requires the SocketCAN tests
    assert link_outage.alive_after, f"the gateway exited on the outage\n{bench.gateway.report()}"
    print(f"down for {link_outage.down_for:.1f} s; reported: {link_outage.reports}")
    sends = [line for line in link_outage.reports if line.startswith("send failed")]
    assert sends, f"the outage was not reported on stdout\n{bench.gateway.report()}"
    # Rate-limited: one report per second of the gateway's clock at most, per kind.
    assert len(sends) <= math.ceil(link_outage.down_for) + 1, link_outage.reports
    report = re.compile(r"(send|receive) failed \(\d+ so far\): .+")
    assert all(report.fullmatch(line) for line in link_outage.reports), link_outage.reports
    frames = list(link_outage.frames_after)
    assert of(frames, EST_A) and of(frames, EST_B) and len(of(frames, STATUS)) >= 3, frames


@dataclass(frozen=True)
class Flood:
    flood_frames: int
    start: float
    end: float
    tcu: tuple[Frame, ...]
    alive_after: bool
    cangen_stderr: str
    #: The gateway's resident memory before the flood and once it is over, kB.
    rss_before: int
    rss_after: int


def rss_kb(pid: int) -> int:
    """Resident set size of process ``pid``, kB (``VmRSS`` of /proc/PID/status)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError(f"no VmRSS for process {pid}")


#: Growth of the gateway's memory through the flood that counts as bounded, kB.
FLOOD_RSS_GROWTH_KB = 4096


@pytest.fixture(scope="module")
def flood(bench: Bench, link_outage: Outage, start_candump, tools) -> Flood:  # type: ignore[no-untyped-def]
    """Step 4: a second of back-to-back frames with an ID no one uses, from cangen."""
    # Two captures: the gateway's frames cannot be lost among the flood's in its own.
    tcu = start_candump("flood-tcu", TCU_FILTER)
    flooded = start_candump("flood", FLOOD_FILTER)
    rss_before = rss_kb(bench.gateway.proc.pid)
    # -g 0: back to back; -i: go on when the kernel has no buffer left (ENOBUFS).
    cangen = subprocess.Popen([tools.cangen, CHANNEL, "-g", "0", "-i", "-I", f"{FLOOD_ID:X}",
                               "-L", "8", "-D", "i"],
                              stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              text=True)
    try:
        time.sleep(1.0)
    finally:
        cangen.send_signal(signal.SIGINT)
        try:
            _, cangen_err = cangen.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            cangen.kill()
            _, cangen_err = cangen.communicate()
    flooded.stop()
    flood_frames = parse(flooded.path.read_text(), strict=False)
    end = flood_frames[-1].timestamp if flood_frames else math.inf
    # The gateway's frames after the flood: some status frames later than its last frame.
    def status_after_flood() -> int:
        return sum(1 for f in of(captured(tcu), STATUS) if f.timestamp > end)

    wait_for(lambda: not bench.gateway.alive() or status_after_flood() >= 3)
    tcu.stop()
    alive = bench.gateway.alive()
    rss_after = rss_kb(bench.gateway.proc.pid) if alive else -1
    note("flood")
    return Flood(len(flood_frames), flood_frames[0].timestamp if flood_frames else math.nan, end,
                 tuple(parse(tcu.path.read_text())), alive, cangen_err, rss_before, rss_after)


def test_gateway_keeps_answering_through_a_flood_of_unrelated_frames(flood: Flood, bench: Bench) -> None:
    print(f"flood: {flood.flood_frames} frames captured over {flood.end - flood.start:.2f} s")
    assert flood.flood_frames >= 100, f"cangen sent no flood: {flood.cangen_stderr}"
    assert flood.alive_after, bench.gateway.report()
    print(f"gateway RSS {flood.rss_before} kB before the flood, {flood.rss_after} kB after")
    assert flood.rss_after - flood.rss_before <= FLOOD_RSS_GROWTH_KB, (flood.rss_before, flood.rss_after)
    frames = list(flood.tcu)
    during = [f for f in frames if flood.start <= f.timestamp <= flood.end]
    after = [f for f in frames if f.timestamp > flood.end]
    assert of(during, EST_A), "no estimates during the flood"
    assert of(after, EST_A) and of(after, EST_B) and len(of(after, STATUS)) >= 3, frames


@dataclass(frozen=True)
class Playback:
    played: int
    play_status: int
    play_stderr: str
    first_played: float
    last_played: float
    crc_before: int | None
    counter_errors_before: int | None
    frames: tuple[Frame, ...]


def _sealed(payload: bytes, counter: int, did: int) -> bytearray:
    """``payload`` with ``counter`` and its valid E2E CRC."""
    data = bytearray(payload)
    data[1] = (data[1] & 0xF0) | counter % COUNTER_MODULO
    data[0] = profile2_crc(data, did)
    return data


@pytest.fixture(scope="module")
def playback(bench: Bench, flood: Flood, start_candump, tools, tool_env  # type: ignore[no-untyped-def]
             ) -> Playback:
    """Step 5: ``canplayer -I`` of a recorded step log, then a bad-CRC and a short frame by ``cansend``."""
    assert bench.recorder.proc.wait(timeout=PROCESS_TIMEOUT) == 0, bench.recorder.report()
    played = parse(bench.step_log.read_text())
    dump = start_candump("playback")
    play = run([tools.canplayer, "-I", str(bench.step_log)], tool_env)
    wait_for(lambda: len(of(captured(dump), *RIG_IDS)) >= len(played))
    rig = of(captured(dump), *RIG_IDS)
    last_played = rig[-1].timestamp if rig else math.inf

    # The gateway's counts before the bad frames, once every frame of the log has been
    # received and checked.
    def status_after(t: float) -> list[dict[str, Any]]:
        return [f.decode() for f in of(captured(dump), STATUS) if f.timestamp > t]

    # The gateway reads at most half a tick's worth of its queue per tick, so in the guest
    # it works through the playback for a while after the last frame: its counts are
    # "before" once three status frames in a row agree.
    def settled() -> bool:
        after = status_after(last_played)
        return len(after) >= 3 and len({(v["CrcErrors"], v["CounterErrors"]) for v in after[-3:]}) == 1

    wait_for(lambda: not bench.gateway.alive() or settled())
    after = status_after(last_played)
    crc_before = after[-1]["CrcErrors"] if after else None
    counter_errors_before = after[-1]["CounterErrors"] if after else None

    # The playback's last RIG_PressuresA frame, sealed with the next counter: with one data
    # bit flipped (the CRC no longer matches), and cut to 7 bytes (the contract says 8).
    msg = MSG["RIG_PressuresA"]
    last_a = of(played, PRESSURES_A)[-1].data
    good = _sealed(last_a, counter_of(last_a) + 1, data_id(msg))
    bad_crc = bytearray(good)
    bad_crc[4] ^= 0x01
    assert not crc_ok(bad_crc, data_id(msg))
    for payload in (bad_crc, good[:7]):
        send = run([tools.cansend, CHANNEL, f"{msg.frame_id:03X}#{payload.hex().upper()}"], tool_env)
        assert send.returncode == 0, send.stderr
    sent_at = time.time()  # the clock of candump's timestamps
    wait_for(lambda: not bench.gateway.alive() or len(status_after(sent_at)) >= 2)
    dump.stop()
    note("playback")
    return Playback(len(played), play.returncode, play.stderr, rig[0].timestamp if rig else math.nan,
                    last_played, crc_before, counter_errors_before, tuple(parse(dump.path.read_text())))


@dataclass(frozen=True)
class GatewayExit:
    status: int | None
    stdout: str
    frames: tuple[Frame, ...]


@pytest.fixture(scope="module")
def gateway_exit(bench: Bench, playback: Playback, start_candump) -> GatewayExit:  # type: ignore[no-untyped-def]
    """Last step: SIGTERM to the gateway."""
    dump = start_candump("exit", TCU_FILTER)
    status = bench.gateway.stop()
    # Its last frame went out before it exited; give candump a moment to write it.
    def stopping_seen() -> bool:
        frames = captured(dump)
        return bool(frames) and frames[-1].decode().get("State") == STATE_STOPPING

    wait_for(stopping_seen, timeout=10)
    dump.stop()
    note("gateway stopped")
    return GatewayExit(status, bench.gateway.stdout(), tuple(parse(dump.path.read_text())))


def test_canplayer_log_drives_the_gateway_and_bad_frames_are_counted(playback: Playback,
                                                                     gateway_exit: GatewayExit,
                                                                     bench: Bench) -> None:
    assert playback.play_status == 0, playback.play_stderr
    frames = list(playback.frames)
    assert len(of(frames, *RIG_IDS)) == playback.played + 2  # the log, the bad frames
    # The gateway estimates from the log. Its first second holds no current (the step
    # comes at 1 s), so both clutches are open: what shows that the gateway received the
    # log is estimates that carry a value ("ok", or "degraded"), which only a current
    # received in the last 10 ms gives. Before the log, with the plant stopped, all are
    # "invalid". (In the emulated guest the gateway cannot take the log's 3100 frames/s as
    # they come: one tick's drain of the receive queue lasts about as long as the playback,
    # the kernel drops what the socket cannot hold, and the counter errors that follow
    # make the inputs "degraded" rather than "ok".)
    for frame_id in (EST_A, EST_B):
        values = [(f.timestamp, f.decode()) for f in of(frames, frame_id)]
        valued = [v["ClutchPressure"] for t, v in values
                  if v["Status"] in (OK, DEGRADED) and t >= playback.first_played]
        assert valued, f"{frame_id:#x}: no estimate from the inputs of the log: {values}"
        assert float(np.median(valued)) <= 0.1, valued
        assert all(v["Status"] == INVALID for t, v in values if t < playback.first_played), values
    # The bad-CRC frame is one CRC error in the status frame (nothing else had a bad CRC);
    # it changed no counter state (no counter error) and the daemon went on sending.
    statuses = [f.decode() for f in of(frames, STATUS)]
    last = statuses[-1]
    assert playback.crc_before == 0 and last["CrcErrors"] == 1, (playback.crc_before, last)
    assert last["CounterErrors"] == playback.counter_errors_before, (playback.counter_errors_before, last)
    assert bench.gateway.proc.returncode == 0 or gateway_exit.status == 0
    # The short frame is not in the status frame (it has no field for it): the summary's
    # "malformed" counts it.
    counts = _GW_COUNTS.search(gateway_exit.stdout)
    assert counts, gateway_exit.stdout
    crc_errors, _counter_errors, _timeouts, malformed, _unknown = map(int, counts.groups())
    assert (crc_errors, malformed) == (1, 1), gateway_exit.stdout


def test_sigterm_stops_the_gateway_with_status_0_a_stopping_frame_and_a_summary(
        gateway_exit: GatewayExit, link_outage: Outage, bench: Bench) -> None:
    assert gateway_exit.status == 0, bench.gateway.report()
    print(gateway_exit.stdout)
    summary = _GW_SUMMARY.search(gateway_exit.stdout)
    counts = _GW_COUNTS.search(gateway_exit.stdout)
    assert summary and counts, gateway_exit.stdout
    ticks, _overruns, received, sent, send_errors, _receive_errors, drops = map(int, summary.groups())
    print(f"kernel drops (SO_RXQ_OVFL) over the session: {drops}")
    assert ticks > 0 and received > 0 and sent > 0, gateway_exit.stdout
    if not link_outage.skipped:
        assert send_errors >= 1, gateway_exit.stdout  # the sends while vcan0 was down
    # The flood's frames never reached the gateway: its receive filters pass only the rig's.
    assert int(counts[5]) == 0, gateway_exit.stdout
    # Its last frame: the status frame with state "stopping".
    tcu = list(gateway_exit.frames)
    assert tcu and tcu[-1].can_id == STATUS and tcu[-1].decode()["State"] == STATE_STOPPING, tcu[-3:]
