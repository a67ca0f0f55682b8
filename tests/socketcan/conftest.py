"""SocketCAN tests: the real tools (candump, cansend, canplayer, cantools) on a real vcan0.

Where they run:

- Where vcan0 is up and a raw CAN socket binds to it (a host with the vcan module after
  ``deploy/vcan-setup.sh``, or inside the ``deploy/vcan-vm`` guest), they run directly.
- Elsewhere each is skipped, and ``test_vcan_basics.py::test_socketcan_tests_in_guest``
  re-runs all the selected ones in one ``deploy/vcan-vm`` guest boot (booting per test
  would cost minutes each), passing only if every one of them passes there.
- If no guest can be had either, that test is skipped with the reason, or fails when
  ``CLUTCH_REQUIRE_SOCKETCAN=1`` (CI sets it), so CI never passes without them.

The guest is software-emulated (QEMU TCG), 15-40x slower than the host: the Python
plant cannot keep its 1 ms tick there. The rig traffic that must come at its real rate is
therefore recorded on the host beforehand (``clutch-plant record``, :data:`RIG_LOGS`),
where it runs fast, and played into vcan0 by ``canplayer`` (C, which keeps the log's
pace). The tests judge behaviour (frames both ways, E2E, status honesty, link faults,
signals); the accuracy of the estimates is judged on the host.

To add a test, put it in a ``test_*.py`` here and use the fixtures below: ``candump``
(a capture already listening on vcan0), ``tools`` (paths of the commands),
``tool_env`` (the environment to run them in) and ``rig_logs`` (the recorded rig
traffic); ``start_candump`` starts captures that last across the tests of a module (for
tests that share long-running processes). ``test_guest_harness.py`` holds the tests of
this harness itself, which run where pytest runs, never in the guest.
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import pytest

from clutch_gateway.dbc.kernels import ensure_ahead_of_time

CHANNEL = "vcan0"
HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
REQUIRE_ENV = "CLUTCH_REQUIRE_SOCKETCAN"
#: deploy/vcan-vm's status when it could not start the guest (apt, kernel, QEMU).
VCAN_VM_UNAVAILABLE = 125
#: Items that use this fixture run the others in the guest instead of being run there.
GUEST_RUNNER_FIXTURE = "guest_run"
#: Numba compiles for the CPU it runs on, and the guest's emulated CPU is not the host's,
#: so the plant would compile its functions in every fresh checkout's first guest run,
#: which takes minutes under emulation. With numba's portable target on both sides, the
#: functions that a short run of the plant on the host compiles and caches (in the
#: virtual environment) are valid in the guest too.
GUEST_NUMBA_ENV = {"NUMBA_CPU_NAME": "generic"}
#: A run of vcan-vm that is still going by then is stuck. The guest's run took 6-21
#: minutes on a shared 2-core machine with a CPU-bound process beside it; the guest gets
#: this less a minute (the rest is apt fetching QEMU and the kernel on a fresh machine).
GUEST_RUN_TIMEOUT = 2700
#: pytest's options in the guest: every outcome in the short summary, the failures'
#: tracebacks short, so that the host's failure message can carry them whole.
GUEST_PYTEST_ARGS = ("-p", "no:cacheprovider", "-rA", "--tb=short")
#: The module of this harness's own tests: run where pytest runs, never in the guest.
HARNESS_TESTS = "test_guest_harness.py"
#: The rig traffic the tests play with canplayer: log name -> ``clutch-plant record``
#: arguments. The step scenario (3 s, clutch A's current 0 -> 0.3 A -> 0 at 1 s and 2 s)
#: on the ideal rig with ideal sensors: its currents are piecewise constant (the default
#: rig reports the coil's current, which ramps behind the driver's dead time and lag), so a
#: gateway that takes its frames late or loses some still holds the same current values as
#: one that takes them all on time (see test_gateway_vcan.py's replay test). Its first
#: second, where any rig traffic will do.
RIG_LOGS: dict[str, tuple[str, ...]] = {
    "step": ("--scenario", "step", "--noiseless", "--ideal"),
    "step-1s": ("--scenario", "step", "--noiseless", "--ideal", "--duration", "1"),
}
#: Folder of the recorded logs: set for the guest's run, where recording would take minutes.
RIG_LOGS_ENV = "CLUTCH_SOCKETCAN_RIG_LOGS"

_CANDUMP_LINE = re.compile(r"^\((?P<ts>\d+\.\d+)\) \S+ (?P<id>[0-9A-F]{3,8})#(?P<data>[0-9A-F]*)")

_guest_nodeids = pytest.StashKey[list[str]]()


def _vcan_missing() -> str | None:
    """Why vcan0 cannot be used here, or None when it can."""
    try:
        link = subprocess.run(["ip", "-o", "link", "show", CHANNEL], capture_output=True, text=True,
                              check=False)
    except FileNotFoundError:
        return "no `ip` command"
    if link.returncode != 0:
        return f"no {CHANNEL} (`ip link show {CHANNEL}`: {link.stderr.strip()})"
    if not re.search(r"[<,]UP[,>]", link.stdout):
        return f"{CHANNEL} is down (deploy/vcan-setup.sh brings it up)"
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as sock:
            sock.bind((CHANNEL,))
    except OSError as err:
        return f"a raw CAN socket cannot bind to {CHANNEL}: {err}"
    return None


VCAN_MISSING = _vcan_missing()


def unavailable(reason: str) -> None:
    """Skip for a missing prerequisite, or fail when CI demands the SocketCAN tests."""
    if os.environ.get(REQUIRE_ENV) == "1":
        pytest.fail(f"{reason} ({REQUIRE_ENV}=1 makes this a failure)", pytrace=False)
    pytest.skip(reason)


#: Its module runs last: it keeps two paced processes busy for minutes, and the tests of
#: the gateway on played logs, whose timing the guest's speed sets, run before it.
LAST_MODULE = "test_closed_loop_vcan.py"


@pytest.hookimpl(trylast=True)  # after -k/-m/--deselect: the guest re-runs what is selected
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    items.sort(key=lambda item: item.path.name == LAST_MODULE)  # stable: the rest keep their order
    ours = [item for item in items if HERE in item.path.parents and item.path.name != HARNESS_TESTS]
    tests = [item for item in ours if GUEST_RUNNER_FIXTURE not in getattr(item, "fixturenames", ())]
    config.stash[_guest_nodeids] = [item.nodeid for item in tests]
    if VCAN_MISSING is not None:
        skip = pytest.mark.skip(reason=f"{VCAN_MISSING}: runs in the guest of test_socketcan_tests_in_guest")
        for item in tests:
            item.add_marker(skip)


@dataclass(frozen=True)
class GuestRun:
    """The SocketCAN tests of this session, run by pytest inside one vcan-vm guest."""

    nodeids: list[str]
    status: int
    stdout: str
    stderr: str

    def outcomes(self) -> dict[str, int]:
        """pytest's closing counts, e.g. ``{"passed": 3}`` (warnings left out)."""
        for line in reversed(self.stdout.splitlines()):
            m = re.fullmatch(r"=*\s*(\d+ \w+(?:, \d+ \w+)*) in [\d.]+s.*", line.strip())
            if m:
                counts = (part.split(" ") for part in m[1].split(", "))
                return {word: int(n) for n, word in counts if not word.startswith("warning")}
        return {}

    def report(self) -> str:
        """Why the guest's run failed, for the failure message: pytest's failure and error
        sections (each failed test's traceback with its assertion message), its short test
        summary of those outcomes, the closing line, and the end of the stderr (vcan-vm's
        own errors, a crash before pytest began)."""
        lines = self.stdout.splitlines()
        kept: list[str] = []
        section = ""
        for line in lines:
            header = re.fullmatch(r"=+ (.+?) =+", line)
            if header:
                section = header[1]
                if section in ("FAILURES", "ERRORS"):
                    kept.append(line)
                continue
            summary = section == "short test summary info" and not line.startswith(("PASSED ", "SKIPPED "))
            if section in ("FAILURES", "ERRORS") or summary:
                kept.append(line)
        closing = next((line for line in reversed(lines) if re.fullmatch(r"=+ .+ in [\d.]+s.* =+", line)), "")
        if not kept:  # no test failed: pytest itself did, or the guest
            kept = lines[-40:]
        elif closing:
            kept.append(closing)
        return "\n".join([*kept, *self.stderr.splitlines()[-20:]])


@pytest.fixture(scope="session", autouse=True)
def compiled_code() -> None:
    """Replaces the suite's up-front load of every compiled function, for these tests only.

    They run the plant, whose compiled code the rig logs' recording loads (for the guest's
    portable target, :data:`GUEST_NUMBA_ENV`), and the plain-Python ``valve`` estimator. In
    the emulated guest the suite's fixture compiled the UKF's kernel, which no test here
    runs, for several minutes.
    """


@pytest.fixture
def guest_run(request: pytest.FixtureRequest) -> GuestRun:
    if VCAN_MISSING is None:
        pytest.skip(f"{CHANNEL} is usable here: the SocketCAN tests ran on it directly")
    nodeids = request.config.stash[_guest_nodeids]
    if not nodeids:
        pytest.skip("no SocketCAN test is selected")
    if not sys.platform.startswith("linux"):
        unavailable(f"{VCAN_MISSING}, and the vcan-vm guest needs a Linux host")
    env = {**os.environ, **GUEST_NUMBA_ENV}
    # The guest sees the host's root but has its own /tmp: the logs go in the checkout,
    # which it shares writable, and are removed after the run. Recording them also fills
    # numba's cache for the guest (GUEST_NUMBA_ENV).
    # The gateway's commands load its kernels compiled ahead of time (portable code), from
    # the environment the guest shares: built here, not in minutes of emulation there.
    ensure_ahead_of_time(logging.getLogger(__name__))
    with tempfile.TemporaryDirectory(prefix=".socketcan-rig-logs-", dir=ROOT) as logs:
        record_rig_logs(Path(logs), str(Path(sys.executable).parent / "clutch-plant"), env)
        command = [str(ROOT / "deploy" / "vcan-vm"), "--timeout", str(GUEST_RUN_TIMEOUT - 60), "--",
                   sys.executable, "-m", "pytest", *GUEST_PYTEST_ARGS, *nodeids]
        try:
            done = subprocess.run(command, cwd=ROOT, env={**env, RIG_LOGS_ENV: logs},
                                  stdin=subprocess.DEVNULL, capture_output=True, text=True,
                                  timeout=GUEST_RUN_TIMEOUT, check=False)
        except subprocess.TimeoutExpired:
            pytest.fail(f"deploy/vcan-vm did not finish within {GUEST_RUN_TIMEOUT} s", pytrace=False)
    if done.returncode == VCAN_VM_UNAVAILABLE:
        errors = [line for line in done.stderr.splitlines() if line.startswith("vcan-vm: error:")]
        unavailable(f"{VCAN_MISSING}, and no vcan-vm guest: {errors[-1] if errors else done.stderr.strip()}")
    return GuestRun(nodeids, done.returncode, done.stdout, done.stderr)


def record_rig_logs(folder: Path, clutch_plant: str, env: Mapping[str, str]) -> dict[str, Path]:
    """Record each log of :data:`RIG_LOGS` into ``folder`` as ``NAME.log`` (candump format,
    channel vcan0, so that ``canplayer -I`` sends it there); name -> path."""
    logs = {}
    for name, args in RIG_LOGS.items():
        path = folder / f"{name}.log"
        done = subprocess.run([clutch_plant, "record", *args, "--channel", CHANNEL, "--out", str(path)],
                              env=dict(env), stdin=subprocess.DEVNULL, capture_output=True, text=True,
                              check=False)
        assert done.returncode == 0, f"clutch-plant record {' '.join(args)} failed:\n{done.stderr}"
        logs[name] = path
    return logs


@dataclass(frozen=True)
class Tools:
    """The commands the tests run, as separate processes, like a user would."""

    clutch_plant: str
    clutch_gateway: str
    cantools: str
    candump: str
    cansend: str
    canplayer: str
    cangen: str


@pytest.fixture(scope="session")
def tools() -> Tools:
    # The project's commands come from the environment running these tests, which is also
    # the one that vcan-vm puts first on PATH in the guest.
    venv_bin = Path(sys.executable).parent
    found = {name: venv_bin / name for name in ("clutch-plant", "clutch-gateway", "cantools")}
    missing = [str(path) for path in found.values() if not path.is_file()]
    assert not missing, f"not installed in this environment: {missing}"
    can_utils = {name: shutil.which(name) for name in ("candump", "cansend", "canplayer", "cangen")}
    if not all(can_utils.values()):
        unavailable("can-utils is not installed (apt-get install can-utils)")
    return Tools(*(str(p) for p in found.values()), *(str(p) for p in can_utils.values()))


@pytest.fixture(scope="session")
def tool_env(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """Environment of the commands: ``cantools`` imports matplotlib, which wants a writable
    config folder (the guest's home is read-only) and builds its font cache there once."""
    return {**os.environ, "MPLCONFIGDIR": str(tmp_path_factory.mktemp("mplconfig"))}


@pytest.fixture(scope="session")
def rig_logs(tools: Tools, tool_env: dict[str, str],
             tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Name -> path of each recorded log of :data:`RIG_LOGS`: the host's recordings in the
    guest, recorded here otherwise (a host with vcan0 records them in seconds)."""
    given = os.environ.get(RIG_LOGS_ENV)
    if given:
        logs = {name: Path(given) / f"{name}.log" for name in RIG_LOGS}
        missing = [str(path) for path in logs.values() if not path.is_file()]
        assert not missing, f"{RIG_LOGS_ENV}={given} lacks {missing}"
        return logs
    return record_rig_logs(tmp_path_factory.mktemp("rig-logs"), tools.clutch_plant, tool_env)


@dataclass(frozen=True)
class Frame:
    """One line of ``candump -L`` or of a candump-format log."""

    timestamp: float
    can_id: int
    data: bytes


def parse_candump(lines: list[str]) -> list[Frame]:
    """Frames of candump log lines; every line must be one."""
    frames = []
    for line in lines:
        m = _CANDUMP_LINE.match(line)
        assert m, f"not a candump -L line: {line!r}"
        frames.append(Frame(float(m["ts"]), int(m["id"], 16), bytes.fromhex(m["data"])))
    return frames


class Candump:
    """``candump -L`` of vcan0 into a file, listening before the test sends anything.

    ``filters`` are candump's, appended to the interface name (``",200:7E0"`` keeps only
    0x200-0x21F): the kernel then drops every other frame before it reaches candump.
    """

    #: Socket receive buffer: thousands of frames, so that a busy (emulated) machine that
    #: schedules candump late cannot make the kernel drop any (its default holds ~300).
    RCVBUF = 8 * 1024 * 1024

    def __init__(self, path: Path, command: str, filters: str = "") -> None:
        self.path = path
        receivers_before = self._receivers()
        self._out = path.open("w")
        # Line-buffered, so that the file shows every frame candump has read so far; -d
        # reports kernel drops as lines that parse_candump rejects.
        self._proc = subprocess.Popen(
            ["stdbuf", "-oL", command, "-L", "-d", "-r", str(self.RCVBUF), CHANNEL + filters],
            stdout=self._out, stderr=subprocess.PIPE, text=True,
        )
        deadline = time.monotonic() + 60
        while self._receivers() <= receivers_before:
            assert self._proc.poll() is None, f"candump failed: {self._proc.communicate()[1]}"
            assert time.monotonic() < deadline, "candump did not bind to vcan0 within 60 s"
            time.sleep(0.05)

    @staticmethod
    def _receivers() -> int:
        """CAN_RAW receivers bound to vcan0, as the kernel lists them: an unfiltered socket
        in ``rcvlist_all``, a filtered one in ``rcvlist_fil`` (or ``_sff``, ``_inv``...)."""
        lines = [line for path in sorted(Path("/proc/net/can").glob("rcvlist_*"))
                 for line in path.read_text().splitlines()]
        return sum(1 for line in lines if line.split()[:1] == [CHANNEL])

    def lines(self) -> list[str]:
        return self.path.read_text().splitlines()

    def collect(self, count: int, timeout: float = 120.0) -> list[Frame]:
        """Wait until ``count`` frames are captured (or ``timeout`` s pass), stop, parse."""
        deadline = time.monotonic() + timeout
        while len(self.lines()) < count and time.monotonic() < deadline:
            time.sleep(0.1)
        self.stop()
        return parse_candump(self.lines())

    def stop(self) -> None:
        if self._proc.poll() is None:
            self._proc.send_signal(signal.SIGINT)
            self._proc.wait(timeout=30)
        self._proc.stderr.close()  # type: ignore[union-attr]
        self._out.close()


@pytest.fixture
def candump(tmp_path: Path, tools: Tools) -> Iterator[Candump]:
    dump = Candump(tmp_path / "candump.log", tools.candump)
    yield dump
    dump.stop()


@pytest.fixture(scope="module")
def start_candump(tmp_path_factory: pytest.TempPathFactory, tools: Tools) -> Iterator[Callable[..., Candump]]:
    """``start(name, filters="")``: a capture that lasts until stopped or the module ends."""
    folder = tmp_path_factory.mktemp("captures")
    started: list[Candump] = []

    def start(name: str, filters: str = "") -> Candump:
        dump = Candump(folder / f"{name}.log", tools.candump, filters)
        started.append(dump)
        return dump

    yield start
    for dump in started:
        dump.stop()
