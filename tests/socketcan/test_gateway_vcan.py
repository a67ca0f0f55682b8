"""The gateway daemon on a real SocketCAN vcan0, with the rig's traffic and the standard
tools as separate processes (see conftest.py for where this runs).

One gateway runs through the whole module, as on a rig bench. The module-scoped
fixtures are the steps of that one session, each starting after the one it depends on:
the rig's traffic played into vcan0 and captured with the gateway's answers, the silence
after it, the link taken down and up, a flood of unrelated frames, the log's first second
played and followed by a bad-CRC and a short frame, SIGTERM. Each step keeps what it saw; the
tests judge it. A test selected alone still runs the steps before the one it needs.

The guest that runs these on hosts without CAN is software-emulated (QEMU TCG), 15-40x
slower than the host. Choices made for it:

* The rig's traffic is a log of the step scenario recorded on the host (conftest's
  ``rig_logs``) and played by ``canplayer -I`` at its real rate, 3100 frames/s: the
  Python plant sends only a few of its ticks per second in the guest, fewer under load.
* The gateway runs ``--estimator valve --rate 100`` on both clutches. The valve model is
  plain Python: the ``model`` and ``ukf`` estimators are numba-compiled, which costs
  40-60 s per process on a cold cache in the guest, and the UKF cannot keep 1 kHz there.
  100 Hz is the valve model's own rate (Gao et al. discretise at it).
* Even so the guest's gateway cannot take 3100 frames/s as they come: it reads a few
  dozen frames per tick, skips ticks, and the kernel drops what its socket cannot hold
  (counted, SO_RXQ_OVFL). Nothing here expects it to keep up: the assertions are about
  behaviour (E2E, decoding, counts derived from what was sent, statuses, what a replay of
  the same inputs gives), none about accuracy or timing. Every wait polls for what it
  waits for, with a deadline far beyond what it needs.
* The gateway can still be working through its socket's queue seconds after the bus went
  silent. Its systemd notifications (``$NOTIFY_SOCKET``, bound here) say how many frames
  it has read: a step that judges the gateway after a playback waits until it has read
  them all.
"""

from __future__ import annotations

import itertools
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cantools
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
WAIT = 180.0

_DB = load_database()
MSG = {m.name: m for m in _DB.messages}
RIG_IDS = {MSG[n].frame_id for n in ("RIG_Solenoid", "RIG_PressuresA", "RIG_PressuresB", "RIG_Speeds")}
EST_A, EST_B, STATUS = (MSG[n].frame_id for n in ("TCU_EstimateA", "TCU_EstimateB", "TCU_GatewayStatus"))
TCU_IDS = {EST_A, EST_B, STATUS}
HEALTH_IDS = {MSG[n].frame_id for n in ("TCU_GatewayHealth", "TCU_EstimatorHealth")}
PRESSURES_A = MSG["RIG_PressuresA"].frame_id
#: candump filters: the gateway's frames (0x200-0x21F), the flood's ID.
TCU_FILTER = ",200:7E0"
FLOOD_ID = 0x7FF
FLOOD_FILTER = ",7FF:7FF"
#: Estimate ``Status`` and gateway ``State`` values (the DBC's value tables).
OK, DEGRADED, INVALID = 1, 2, 3
STATE_DEGRADED, STATE_STOPPING = 2, 3
#: Clutch A's estimate on the step's plateau (0.3 A): about 1.2 MPa (the line pressure).
PLATEAU_MPA = 0.6
#: Status frames in a row that make the gateway "quiet" (see :func:`quiet_tail`).
QUIET_STATUS_FRAMES = 4

_LINE = re.compile(r"^\((?P<ts>\d+\.\d+)\) \S+ (?P<id>[0-9A-F]{3,8})#(?P<data>[0-9A-F]*)(?:\s+[RT])?$")
_GW_SUMMARY = re.compile(
    r"ran (\d+) ticks, skipped (\d+) \(overruns\); received (\d+) frames, sent (\d+); "
    r"send errors (\d+), receive errors (\d+), kernel drops (\d+);"
)
_GW_COUNTS = re.compile(
    r"crc errors (\d+), counter errors (\d+), timeouts (\d+), malformed (\d+); unknown (\d+)"
)
_REPLAYED = re.compile(r"replayed .*: [\d.]+ s of log, (\d+) frames, (\d+) ticks, (\d+) gateway frames")
_FRAMES_IN = re.compile(r"frames in (\d+),")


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
    guest most of a CPU, which the gateway needs."""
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


def after_last_rig(frames: list[Frame]) -> list[Frame]:
    """The frames after the last rig frame of a capture, in capture order."""
    last = max((i for i, f in enumerate(frames) if f.can_id in RIG_IDS), default=-1)
    return frames[last + 1:]


def quiet_tail(frames: list[Frame]) -> list[Frame]:
    """The end of a capture where the gateway estimates nothing: the frames after the
    last estimate that carried a value, or that came before the last rig frame.

    The gateway works through the frames its socket queued for a while after the last one
    came (in the guest, seconds), stamping each with the tick that reads it: estimates
    with a value after the last rig frame are legitimate. Once its queue is empty its
    inputs time out within two ticks, and from then on no estimate may carry a value.
    """
    rest = after_last_rig(frames)
    valued = [i for i, f in enumerate(rest) if f.can_id in (EST_A, EST_B) and f.decode()["Status"] != INVALID]
    return rest[max(valued, default=-1) + 1:]


def is_quiet(frames: list[Frame]) -> bool:
    """Whether the gateway has gone quiet: :data:`QUIET_STATUS_FRAMES` status frames, with
    estimates of both clutches, in :func:`quiet_tail`."""
    tail = quiet_tail(frames)
    return len(of(tail, STATUS)) >= QUIET_STATUS_FRAMES and bool(of(tail, EST_A)) and bool(of(tail, EST_B))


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

    def stderr(self) -> str:
        return self.err.read_text()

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


class ServiceStatus:
    """The gateway's ``STATUS=`` notifications (:data:`gateway.sdnotify.STATUS_INTERVAL`,
    1 s apart), received on a ``$NOTIFY_SOCKET`` bound here as systemd binds it.

    They say how many frames the gateway has read, which the bus does not: that is how
    a test knows that the gateway has worked through its socket's queue. A thread reads
    them as they come, so that the socket's queue (a few datagrams) never refuses one.
    """

    def __init__(self) -> None:
        # AF_UNIX paths are limited to 108 bytes: pytest's folders can be longer.
        self.path = Path("/tmp") / f"clutch-notify-{uuid.uuid4().hex[:12]}"
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind(str(self.path))
        self._sock.settimeout(0.25)
        self._lock = threading.Lock()
        self._frames_in: list[tuple[float, int]] = []
        self._closed = threading.Event()
        self._reader = threading.Thread(target=self._read, name="notify-socket", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while not self._closed.is_set():
            try:
                data = self._sock.recv(4096)
            except TimeoutError:
                continue
            for line in data.decode(errors="replace").split("\n"):
                m = _FRAMES_IN.search(line) if line.startswith("STATUS=") else None
                if m:
                    with self._lock:
                        self._frames_in.append((time.time(), int(m[1])))

    def mark(self) -> int:
        """A position in the notifications: those after it came later."""
        with self._lock:
            return len(self._frames_in)

    def drained_since(self, mark: int) -> float | None:
        """When, after ``mark``, the gateway had read every frame queued for it (wall
        clock, as candump stamps), or None if it has not yet.

        Each notification goes out from a tick after that tick's reading, which reads
        until the socket is empty or its time budget is spent, and at least once: two
        in a row with the same count of frames read mean that the second one's tick found
        the socket empty. Frames that were on the bus at ``mark`` were read by then (or
        dropped by the kernel, which counts them).
        """
        with self._lock:
            seen = self._frames_in[mark:]
        return next((t for (_, a), (t, b) in itertools.pairwise(seen) if a == b), None)

    def close(self) -> None:
        self._closed.set()
        self._reader.join()
        self._sock.close()
        self.path.unlink(missing_ok=True)


@dataclass
class Bench:
    gateway: Daemon
    status: ServiceStatus
    #: The rig's traffic, recorded on the host: what canplayer plays (the step scenario,
    #: and its first second for the playback step).
    rig_log: Path
    short_log: Path
    folder: Path


@pytest.fixture(scope="module")
def bench(tools, tool_env, rig_logs: dict[str, Path], tmp_path_factory: pytest.TempPathFactory  # type: ignore[no-untyped-def]
          ) -> Iterator[Bench]:
    global _STARTED
    _STARTED = time.monotonic()
    folder = tmp_path_factory.mktemp("bench")
    status = ServiceStatus()
    gateway = Daemon("gateway", [tools.clutch_gateway, "run", "--interface", "socketcan",
                                 "--channel", CHANNEL, "--estimator", ESTIMATOR, "--rate", str(RATE_HZ)],
                     {**tool_env, "NOTIFY_SOCKET": str(status.path)}, folder)
    try:
        started = wait_for(lambda: not gateway.alive() or "gateway on " in gateway.stdout(), PROCESS_TIMEOUT)
        assert started and gateway.alive(), f"the gateway did not start\n{gateway.report()}"
        note("gateway running")
        yield Bench(gateway, status, rig_logs["step"], rig_logs["step-1s"], folder)
    finally:
        gateway.stop()
        status.close()


@dataclass(frozen=True)
class Played:
    """One ``canplayer -I`` of the rig's log into vcan0, captured with the gateway's answers."""

    status: int
    stderr: str
    #: Frames of the log.
    played: int
    #: The capture: from before the playback until the gateway went quiet after it.
    path: Path
    frames: tuple[Frame, ...]
    #: Whether it went quiet (see :func:`is_quiet`) before the capture was stopped.
    quiet: bool
    #: When the gateway had read every frame of the log (:meth:`ServiceStatus.drained_since`,
    #: candump's clock); None if it had not before the capture was stopped.
    drained_at: float | None

    def settled(self) -> list[Frame]:
        """The frames of the capture after the gateway had read every frame of the log."""
        at = math.inf if self.drained_at is None else self.drained_at
        return [f for f in self.frames if f.timestamp > at]


def play_and_capture(name: str, log: Path, bench: Bench, start_candump, tools, tool_env  # type: ignore[no-untyped-def]
                     ) -> tuple[Played, Any]:
    """Play ``log`` while capturing everything, then wait until every frame of it is
    captured, the gateway has read them all (in the guest it can be seconds behind the
    bus) and has gone quiet, with :data:`QUIET_STATUS_FRAMES` status frames after it had
    read them. The capture is still running on return."""
    played = parse(log.read_text())
    dump = start_candump(name)
    play = run([tools.canplayer, "-I", str(log)], tool_env)
    wait_for(lambda: len(of(captured(dump), *RIG_IDS)) >= len(played))
    mark = bench.status.mark()

    def settled() -> bool:
        at = bench.status.drained_since(mark)
        frames = captured(dump)
        return (at is not None and is_quiet(frames)
                and len([f for f in of(frames, STATUS) if f.timestamp > at]) >= QUIET_STATUS_FRAMES)

    quiet = wait_for(lambda: not bench.gateway.alive() or settled())
    drained_at = bench.status.drained_since(mark)
    text = dump.path.read_text()
    path = bench.folder / f"{name}.log"
    path.write_text(text[: text.rfind("\n") + 1])
    frames = tuple(parse(path.read_text()))
    return Played(play.returncode, play.stderr, len(played), path, frames, quiet, drained_at), dump


@pytest.fixture(scope="module")
def live(bench: Bench, start_candump, tools, tool_env) -> Played:  # type: ignore[no-untyped-def]
    """Step 1: the rig's step traffic at its real rate and the gateway's answers, in one
    capture, until the gateway has gone quiet after it."""
    result, dump = play_and_capture("live", bench.rig_log, bench, start_candump, tools, tool_env)
    dump.stop()
    note("live playback captured")
    return result


@dataclass(frozen=True)
class Analyses:
    decode: Tool
    replay: Tool
    rig_lines: int
    tcu_lines: int
    replay_out: Path
    #: The replay of the rig's log as recorded, every frame on its 1 ms schedule.
    log_replay: Tool
    log_replay_out: Path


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


@pytest.fixture(scope="module")
def analyses(live: Played, bench: Bench, tools, tool_env) -> Iterator[Analyses]:  # type: ignore[no-untyped-def]
    """``cantools decode`` and ``clutch-gateway replay`` of the live capture, and the replay
    of the rig's log, side by side (each takes 30-60 s in the guest, mostly imports)."""
    # The rig's frames alone for the replay: its output then holds only its own TCU frames.
    lines = list(zip(live.path.read_text().splitlines(), live.frames, strict=True))
    rig_lines = [line for line, f in lines if f.can_id in RIG_IDS]
    rig_log = live.path.with_name("rig.log")
    rig_log.write_text("\n".join(rig_lines) + "\n")
    # The gateway's frames alone for cantools, which takes most of a minute per 10 000 lines in the guest.
    tcu_lines = [line for line, f in lines if f.can_id not in RIG_IDS]
    tcu_log = live.path.with_name("tcu.log")
    tcu_log.write_text("\n".join(tcu_lines) + "\n")
    out = live.path.with_name("replayed.log")
    log_out = live.path.with_name("log-replayed.log")

    def replay(log: Path, to: Path) -> Tool:
        return Tool([tools.clutch_gateway, "replay", str(log), "--estimator", ESTIMATOR,
                     "--rate", str(RATE_HZ), "--out", str(to)], tool_env)

    started = Analyses(
        Tool([tools.cantools, "decode", "--single-line", str(DBC)], tool_env, stdin=tcu_log),
        replay(rig_log, out), len(rig_lines), len(tcu_lines), out, replay(bench.rig_log, log_out), log_out)
    yield started
    for tool in (started.decode, started.replay, started.log_replay):
        if tool.proc.poll() is None:
            tool.proc.kill()
        tool.proc.communicate()


def test_live_gateway_answers_the_rig_with_valid_frames(live: Played, analyses: Analyses,
                                                        db: cantools.database.can.Database) -> None:
    assert live.status == 0, live.stderr
    frames = list(live.frames)
    est_a, est_b, status = of(frames, EST_A), of(frames, EST_B), of(frames, STATUS)
    print(f"live capture: {len(frames)} frames, {len(of(frames, *RIG_IDS))} of the rig, "
          f"{len(est_a)} + {len(est_b)} estimates, {len(status)} status frames")
    # The kernel delivered the whole log to the capture.
    assert len(of(frames, *RIG_IDS)) == live.played
    assert est_a and est_b and len(status) >= 2, frames[-20:]

    # Every frame of the gateway decodes with the contract (the rig's log is the plant's,
    # which test_vcan_basics.py decodes).
    decoded = analyses.decode.result()
    assert decoded.returncode == 0, decoded.stderr
    lines = decoded.stdout.splitlines()
    assert len(lines) == len(of(frames, *TCU_IDS, *HEALTH_IDS)) == analyses.tcu_lines
    names = {m.name for m in db.messages}
    for line in lines:
        m = re.search(r" :: (\w+)\(", line)
        assert m and m[1] in names, f"cantools could not decode: {line}"

    # The E2E protection of every frame: a valid CRC, and counters that run on without a
    # gap (the log's, and the gateway's, which seals only what it sends).
    for frame_id in RIG_IDS | TCU_IDS:
        mine = of(frames, frame_id)
        did = data_id(db.get_message_by_frame_id(frame_id))
        assert all(crc_ok(f.data, did) for f in mine), hex(frame_id)
        steps = {(counter_of(b.data) - counter_of(a.data)) % COUNTER_MODULO
                 for a, b in itertools.pairwise(mine)}
        assert steps <= {1}, f"{frame_id:#x}: counter steps {steps}"

    # The status frame goes out once per 100 ms slot of the gateway's schedule, on a tick
    # that also sends both estimates, and one frame for the slots a late tick missed: from
    # one status frame to the next (the estimates of the next one's tick included) the
    # gateway ran 1 to 10 ticks at 100 Hz, whatever it skipped.
    at = {id(f): i for i, f in enumerate(frames)}
    for a, b in itertools.pairwise(status):
        between = frames[at[id(a)] + 1: at[id(b)]]
        per_slot = (len(of(between, EST_A)), len(of(between, EST_B)))
        assert all(1 <= n <= RATE_HZ // 10 for n in per_slot), (per_slot, a, b)

    # What the estimates carry: the valve model on both clutches, a status for each, and
    # clutch A's step seen (the plateau at 0.3 A) in the estimates that are not invalid.
    values_a = [f.decode() for f in est_a]
    values_b = [f.decode() for f in est_b]
    assert {v["Source"] for v in values_a + values_b} == {2}  # valve
    valid_a = [v["ClutchPressure"] for v in values_a if v["Status"] in (OK, DEGRADED)]
    assert valid_a and max(valid_a) >= PLATEAU_MPA, valid_a
    assert min(valid_a) <= 0.1, valid_a  # and before or after it, the open clutch


def _valued(frames: list[Frame], frame_id: int) -> list[int]:
    """Raw ``ClutchPressure`` (DBC units of 0.1 kPa) of the estimates that carry a value, in
    order, each run of equal values once."""
    msg = _DB.get_message_by_frame_id(frame_id)
    raw = []
    for f in of(frames, frame_id):
        v = msg.decode(f.data, decode_choices=False, scaling=False)
        if v["Status"] in (OK, DEGRADED):
            raw.append(int(v["ClutchPressure"]))
    return [k for k, _ in itertools.groupby(raw)]


def _unmatched(live: list[int], replay: list[int], tolerance: int) -> int | None:
    """Index of the first value of ``live`` that ``replay`` does not hold, in the same
    order, to within ``tolerance``; None if ``live`` is such a subsequence of ``replay``.
    (Matching each value to the earliest fitting one after the last match is optimal.)"""
    j = 0
    for i, value in enumerate(live):
        while j < len(replay) and abs(replay[j] - value) > tolerance:
            j += 1
        if j == len(replay):
            return i
    return None


#: Raw units of ClutchPressure by which two estimates of the same step may differ: the
#: live gateway's tick times are the monotonic clock's, the replays' the logs' stamps (the
#: capture's at epoch scale, float resolution 0.24 us), so the same step's length can
#: differ in its last digits, and an estimate that lands near a rounding boundary by one unit.
SAME_ESTIMATE_RAW = 1


def test_replay_of_the_live_capture_reproduces_the_live_estimates(live: Played, analyses: Analyses) -> None:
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
    log_replay = analyses.log_replay.result()
    assert log_replay.returncode == 0, log_replay.stderr
    from_log = [f for f in parse(analyses.log_replay_out.read_text()) if f.can_id in TCU_IDS]

    # The same inputs. The live gateway took the log's frames late (its socket's queue), on
    # its own 10 ms grid, skipped ticks, and lost the frames the kernel dropped; the replay
    # of the capture takes every frame at its capture stamp, where the guest's canplayer
    # left gaps, over which the inputs time out for a tick or more. What each held at each
    # tick is still one of the log's current values, which are piecewise constant (ideal
    # sensors), reached in the log's order. The valve model, stepped at 10 ms over a held
    # current (the longer step after a skipped tick or a timed-out input is split into
    # 10 ms ones), then gives after n steps from the value it had settled at what it gives
    # after n steps on the log's own schedule, where every tick has fresh inputs: only
    # the times differ. Each current lasts a second, 60 time constants, so all settle
    # before it changes. Hence: the estimates that carry a value, live and replayed from
    # the capture, are each, in order, a subsequence of those of the replay of the log,
    # equal to the bit of the DBC's resolution (SAME_ESTIMATE_RAW). (In the guest the live
    # gateway's ticks are often far apart, so it may show only the settled values.)
    for clutch, frame_id in (("A", EST_A), ("B", EST_B)):
        reference = _valued(from_log, frame_id)
        print(f"clutch {clutch}: the log's {len(reference)} distinct estimates {reference}")
        for name, frames in (("live", list(live.frames)), ("replayed from the capture", replayed)):
            values = _valued(frames, frame_id)
            print(f"  {name}: {len(values)} {values}")
            assert values, f"clutch {clutch}: no {name} estimate with a value"
            miss = _unmatched(values, reference, SAME_ESTIMATE_RAW)
            assert miss is None, (f"clutch {clutch}: the {name} estimate {values[miss]} (raw, distinct "
                                  f"one {miss + 1}) is not among the log's after {values[:miss]}: "
                                  f"{name} {values}, the log's {reference}")


def test_rig_silence_times_out_the_inputs_and_invalidates_the_estimates(live: Played) -> None:
    frames = list(live.frames)
    assert live.quiet, (f"the gateway read every frame at {live.drained_at} (None: not within {WAIT} s), "
                        "or its estimates still carry values after the playback ended:\n"
                        f"{[(hex(f.can_id), f.decode()) for f in after_last_rig(frames)[-12:]]}")
    tail = quiet_tail(frames)
    before = [f.decode() for f in of(frames[: len(frames) - len(after_last_rig(frames))], STATUS)]
    # The status frames once the gateway had read every frame of the log (in the guest
    # seconds after the bus went silent; in the meantime its inputs time out and come
    # back as it works through its queue a few frames a tick). It read the last one at
    # least a second before (two notifications a second apart with the same count), so
    # by then every input has timed out (RIG_Speeds, the slowest, 50 ms after its last).
    settled = [f.decode() for f in of(live.settled(), STATUS)]
    assert before and len(settled) >= QUIET_STATUS_FRAMES, frames[-20:]
    # Each input times out once after its last frame, and is counted once per silence:
    # the count rose from before the silence and then stays put (counted on every tick
    # it would rise by up to four per tick, 40 between two status frames).
    print(f"timeouts before the silence {before[-1]['Timeouts']}, "
          f"once the gateway had read every frame {[v['Timeouts'] for v in settled]}")
    timeouts = {v["Timeouts"] for v in settled}
    assert len(timeouts) == 1 and timeouts.pop() > before[-1]["Timeouts"], (before[-3:], settled)
    assert {v["State"] for v in settled} == {STATE_DEGRADED}, settled
    # Without inputs no estimate carries a value: invalid, zero, the largest std.
    for frame_id in (EST_A, EST_B):
        late = [f.decode() for f in of(tail, frame_id)]
        assert late, frame_id  # all "invalid", as quiet_tail found them
        assert all(abs(v["ClutchPressure"]) < 1e-6 and v["ClutchPressureStd"] > 6.5 for v in late), late


@dataclass(frozen=True)
class Outage:
    skipped: str | None = None
    down_for: float = 0.0
    reports: tuple[str, ...] = ()
    alive_after: bool = False
    frames_after: tuple[Frame, ...] = ()


@pytest.fixture(scope="module")
def link_outage(bench: Bench, live: Played, start_candump) -> Iterator[Outage]:  # type: ignore[no-untyped-def]
    """Step 3: ``ip link set vcan0 down`` for a second or two, then up, under the running gateway."""
    ip = shutil.which("ip")
    if ip is None or os.geteuid() != 0:
        yield Outage(skipped="taking vcan0 down needs `ip` and root (the guest has both)")
        return
    before = len(bench.gateway.stderr())
    down = subprocess.run([ip, "link", "set", CHANNEL, "down"], capture_output=True, text=True, check=False)
    assert down.returncode == 0, down.stderr
    went_down = time.monotonic()
    try:
        # The gateway's next sends fail; it logs that as a warning (stderr), at most once a
        # second. Long enough down for a second report.
        wait_for(lambda: "send failed" in bench.gateway.stderr()[before:] or not bench.gateway.alive())
        time.sleep(1.5)
    finally:
        up = subprocess.run([ip, "link", "set", CHANNEL, "up"], capture_output=True, text=True, check=False)
        down_for = time.monotonic() - went_down
    assert up.returncode == 0, up.stderr
    reports = tuple(line.removeprefix("warning: ") for line in bench.gateway.stderr()[before:].splitlines()
                    if "failed" in line)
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
    assert sends, f"the outage was not reported\n{bench.gateway.report()}"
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
    #: The log played again, up to the gateway's quiet after it.
    log: Played
    #: The gateway's counts in its last status frame before the bad frames.
    crc_before: int | None
    counter_errors_before: int | None
    #: The whole capture: the log, the quiet, the bad frames and what followed.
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
    """Step 5: ``canplayer -I`` of the step's first second, then a bad-CRC and a short frame
    by ``cansend``."""
    log, dump = play_and_capture("playback", bench.short_log, bench, start_candump, tools, tool_env)
    # The gateway's counts once it has gone quiet: every frame of the log received and checked.
    quiet = of(quiet_tail(list(log.frames)), STATUS)
    crc_before = quiet[-1].decode()["CrcErrors"] if quiet else None
    counter_errors_before = quiet[-1].decode()["CounterErrors"] if quiet else None

    # The log's last RIG_PressuresA frame, sealed with the next counter: with one data bit
    # flipped (the CRC no longer matches), and cut to 7 bytes (the contract says 8).
    msg = MSG["RIG_PressuresA"]
    last_a = of(parse(bench.short_log.read_text()), PRESSURES_A)[-1].data
    good = _sealed(last_a, counter_of(last_a) + 1, data_id(msg))
    bad_crc = bytearray(good)
    bad_crc[4] ^= 0x01
    assert not crc_ok(bad_crc, data_id(msg))
    for payload in (bad_crc, good[:7]):
        send = run([tools.cansend, CHANNEL, f"{msg.frame_id:03X}#{payload.hex().upper()}"], tool_env)
        assert send.returncode == 0, send.stderr
    # Two status frames after the bad frames: the gateway, quiet, read them on its next tick.
    wait_for(lambda: not bench.gateway.alive() or len(of(after_last_rig(captured(dump)), STATUS)) >= 2)
    dump.stop()
    note("playback")
    return Playback(log, crc_before, counter_errors_before, tuple(parse(dump.path.read_text())))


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
    assert playback.log.status == 0, playback.log.stderr
    assert playback.log.quiet, (f"the gateway did not read every frame (at {playback.log.drained_at}) and go "
                                f"quiet after the log\n{bench.gateway.report()}")
    frames = list(playback.frames)
    assert len(of(frames, *RIG_IDS)) == playback.log.played + 2  # the log, the bad frames
    # The gateway estimates from the log: before it, after the silence of the earlier
    # steps, every estimate is "invalid"; from the log's frames it makes estimates that
    # carry a value ("ok", or "degraded" while the kernel drops frames and the counter
    # errors follow): both clutches open, as the step's first second holds no current.
    first = next(i for i, f in enumerate(frames) if f.can_id in RIG_IDS)
    for frame_id in (EST_A, EST_B):
        before = [f.decode() for f in of(frames[:first], frame_id)]
        assert all(v["Status"] == INVALID for v in before), before
        valued = [v["ClutchPressure"] for v in (f.decode() for f in of(frames[first:], frame_id))
                  if v["Status"] in (OK, DEGRADED)]
        assert valued, f"{frame_id:#x}: no estimate from the inputs of the log"
        assert max(valued) <= 0.1, valued
    # The bad-CRC frame is one CRC error in the status frame (nothing else had a bad CRC);
    # it changed no counter state (no counter error) and the daemon went on sending.
    last = of(frames, STATUS)[-1].decode()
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
        gateway_exit: GatewayExit, link_outage: Outage, live: Played, playback: Playback,
        bench: Bench) -> None:
    assert gateway_exit.status == 0, bench.gateway.report()
    print(gateway_exit.stdout)
    summary = _GW_SUMMARY.search(gateway_exit.stdout)
    counts = _GW_COUNTS.search(gateway_exit.stdout)
    assert summary and counts, gateway_exit.stdout
    ticks, _overruns, received, sent, send_errors, _receive_errors, drops = map(int, summary.groups())
    print(f"kernel drops (SO_RXQ_OVFL) over the session: {drops}")
    assert ticks > 0 and sent > 0, gateway_exit.stdout
    # Every rig frame of the session (the two logs, the two bad frames) reached the
    # gateway's socket: it either read it or the kernel dropped it, and counted that.
    rig_frames = live.played + playback.log.played + 2
    assert received + drops == rig_frames, (received, drops, rig_frames, gateway_exit.stdout)
    if not link_outage.skipped:
        assert send_errors >= 1, gateway_exit.stdout  # the sends while vcan0 was down
    # The flood's frames never reached the gateway: its receive filters pass only the rig's.
    assert int(counts[5]) == 0, gateway_exit.stdout
    # Its last frame: the status frame with state "stopping".
    tcu = list(gateway_exit.frames)
    assert tcu and tcu[-1].can_id == STATUS and tcu[-1].decode()["State"] == STATE_STOPPING, tcu[-3:]
