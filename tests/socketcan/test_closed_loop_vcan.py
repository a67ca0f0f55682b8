"""The closed loop on a real vcan0: rig and TCU as separate processes, the TCU killed and restarted.

``clutch-plant run --command bus`` (the rig in HIL mode) and ``clutch-gateway run --control``
(the TCU's clutch-pressure controller) run as two processes on vcan0, each with its own
socket, as on a bench; ``candump`` records what both send. One session through the
module: the loop closed, the gateway killed with SIGKILL (no last frame, nothing cleaned
up: a TCU that loses power), a second gateway started. The tests judge that session.

What the rig documents (docs/control.md, section 4): it applies a command while its last
valid frame is at most 3 cycles old, so it drives 0 A at the latest on the 4th tick after
it, counts each fall into the safe state, and returns to the command with the first valid
frame. In ticks, what a capture shows after the last command frame: the rig's next
``RIG_Solenoid`` frame may have been simulated before it drained that command (it frames a
tick before waiting for its deadline), the one after it drained it at the latest, and
three more ticks may still apply it; every rig frame after those five carries 0 A.

The guest (conftest.py) is 15-40x slower than the host: neither the rig's 1 ms tick nor the
gateway's 1 kHz loop fits in 1 ms of its wall time. Both run paced (``--pace``,
:data:`PACE`): simulated time runs at :data:`PACE` s per wall second, so each tick has
1 / PACE ms of wall time, and every tick is run and sent. Their logic, the DBC's cycle
times, the rig's 3-cycle command staleness and the gateway's input timeouts (5 periods)
are unchanged in simulated time: the loop is the real-time one, 1 / PACE times slower.
The rest as on a bench, with two choices:

* The rig runs ``--ideal --noiseless``: its ``RIG_Solenoid`` current is then the current
  it applies (the default rig reports the coil's, which lags the driver behind a dead time
  and hysteresis, with sensor noise), to the frame's resolution, which is how the tests
  tell a command applied.
* The gateway runs the plain-Python ``valve`` estimator (test_gateway_vcan.py says why),
  at its own 100 Hz within the 1 kHz loop that sends ``TCU_SolenoidCommand`` every tick.
  Its trajectory holds clutch A at 0.8 MPa for an hour, so that control is on whenever a
  gateway runs, the restarted one from its first tick.

Bounds are in frames and ticks; every wait polls, with a deadline far beyond what it needs
(the waits that include a process's start-up, imports and warm-up, the longest).
"""

from __future__ import annotations

import re
import signal
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field

import pytest

from clutch_gateway.dbc import load_database

from .test_gateway_vcan import PROCESS_TIMEOUT, Daemon, Frame, captured, note, of, parse, wait_for

CHANNEL = "vcan0"
#: Simulated s per wall s of both processes: a tick has 100 ms of the guest's wall time,
#: against a work per tick measured there at 9-20 ms (p50) and up to 80 ms (p99) with both
#: processes running on a loaded host (docs/control.md, section 8).
PACE = 0.01
_DB = load_database()
SOLENOID = _DB.get_message_by_name("RIG_Solenoid").frame_id
SPEEDS = _DB.get_message_by_name("RIG_Speeds").frame_id
COMMAND = _DB.get_message_by_name("TCU_SolenoidCommand").frame_id
#: candump filters: the rig's currents and speeds, the TCU's commands.
FILTER = f",{SOLENOID:03X}:7FF,{SPEEDS:03X}:7FF,{COMMAND:03X}:7FF"
#: ``ControlStateA/B``: active.
ACTIVE = 1
#: The trajectory's target and the nominal static map's current for it: 0.066 A + 0.8 MPa
#: / 6.4 MPa/A, plus what the feedback adds (docs/control.md).
TARGET = 8.0e5
TRAJECTORY = f"""[meta]
name = "hold-a"
description = "clutch A held at {TARGET / 1e6:g} MPa for an hour"

[clutch.A]
t = [0.0, 3600.0]
pressure = [{TARGET:.1f}, {TARGET:.1f}]
"""
#: Rig frames after the last command that may still carry it (module docstring): 2 + 3.
MAX_FRAMES_WITH_COMMAND = 5
#: Rig frames to see after the kill: past the bound, and some more at 0 A.
FRAMES_AFTER_KILL = MAX_FRAMES_WITH_COMMAND + 5
#: Rig frames at a commanded current to see, before the kill and after the restart.
FOLLOWING = 20
#: Commands a rig frame's current is looked for among: the last 200 ms of simulated time.
RECENT_COMMANDS = 200
#: The rig's current sense resolution and the command's, A: equal values within this.
CURRENT_TOLERANCE = 5e-3
#: Longest wait for frames once both processes run: the loop closes within tens of ticks,
#: seconds of the guest's wall time.
WAIT = 180.0

_RIG_SUMMARY = re.compile(r"safe state entered (\d+) times, (\d+) ticks at 0 A")
_RIG_TICKS = re.compile(r"sent \d+ frames in (\d+) ticks; skipped ticks (\d+);.*work per tick p50 (\d+) us, "
                        r"p99 (\d+) us, max (\d+) us of wall time")
_GW_TICKS = re.compile(r"ran (\d+) ticks, skipped (\d+) \(overruns\);.*work per tick p50 (\d+) us, "
                       r"p99 (\d+) us, max (\d+) us of wall time")


def _solenoid(f: Frame) -> tuple[float, float]:
    v = _DB.decode_message(f.can_id, f.data, decode_choices=False)
    return float(v["CurrentA"]), float(v["CurrentB"])


def _command(f: Frame) -> tuple[int, float]:
    v = _DB.decode_message(f.can_id, f.data, decode_choices=False)
    return int(v["ControlStateA"]), float(v["CurrentCmdA"])


@dataclass
class Following:
    """The rig's current A in each of its frames that comes after an active command and
    equals (to the resolution) a recent command current, nonzero: the command applied.

    Fed a capture as it grows, each frame decoded once: the emulated guest's CPU is the
    loops'."""

    active: bool = False
    sent: deque[float] = field(default_factory=lambda: deque(maxlen=RECENT_COMMANDS))
    followed: list[float] = field(default_factory=list)
    fed: int = 0

    def feed(self, frames: Iterable[Frame]) -> list[float]:
        for f in frames:
            self.fed += 1
            if f.can_id == COMMAND:
                state, current = _command(f)
                self.active = self.active or state == ACTIVE
                self.sent.append(current)
            elif f.can_id == SOLENOID and self.active:
                rig = _solenoid(f)[0]
                if rig > 0.1 and any(abs(rig - c) <= CURRENT_TOLERANCE for c in self.sent):
                    self.followed.append(rig)
        return self.followed


def _followed(frames: list[Frame]) -> list[float]:
    return Following().feed(frames)


def _follows(dump, start: int) -> Callable[[], bool]:  # type: ignore[no-untyped-def]
    """Whether, after capture index ``start``, the TCU commands in state active and the rig
    has sent :data:`FOLLOWING` frames at its commanded current (a poll for :func:`wait_for`)."""
    following = Following()

    def poll() -> bool:
        frames = captured(dump)
        following.feed(frames[start + following.fed:])
        return len(following.followed) >= FOLLOWING

    return poll


def _what_was_seen(dump, start: int = 0) -> str:  # type: ignore[no-untyped-def]
    """The capture after ``start`` in a few numbers, for a failure message."""
    frames = captured(dump)[start:]
    states = [_command(f)[0] for f in of(frames, COMMAND)]
    rig = [round(_solenoid(f)[0], 4) for f in of(frames, SOLENOID)]
    cmds = [round(_command(f)[1], 4) for f in of(frames, COMMAND)]
    return (f"capture after frame {start}: {len(states)} commands (states off/active/hold "
            f"{states.count(0)}/{states.count(ACTIVE)}/{states.count(2)}, last currents {cmds[-5:]}), "
            f"{len(rig)} RIG_Solenoid (last currents A {rig[-8:]}), {len(of(frames, SPEEDS))} RIG_Speeds")


@dataclass(frozen=True)
class Session:
    frames: list[Frame]
    #: Capture indices: the first command of each gateway, the kill (the capture's length then).
    first: int
    killed_at: int
    second: int
    rig_stdout: str
    rig_status: int | None
    killed_status: int | None
    gateway_stdout: str


@pytest.fixture(scope="module")
def session(tools, tool_env, start_candump, tmp_path_factory: pytest.TempPathFactory  # type: ignore[no-untyped-def]
            ) -> Iterator[Session]:
    started = time.monotonic()
    folder = tmp_path_factory.mktemp("closed-loop")
    trajectory = folder / "hold-a.toml"
    trajectory.write_text(TRAJECTORY)
    gateway_args = [tools.clutch_gateway, "run", "--interface", "socketcan", "--channel", CHANNEL,
                    "--estimator", "valve", "--control", str(trajectory), "--pace", str(PACE)]
    dump = start_candump("closed-loop", FILTER)
    # Rig and gateway start together: in the guest each takes a minute or two to import
    # and warm up, and whichever comes first waits for the other as on a bench (the rig
    # in its safe state, the gateway holding on estimates that are not ok).
    rig = Daemon("rig", [tools.clutch_plant, "run", "--interface", "socketcan", "--channel", CHANNEL,
                         "--scenario", "step", "--duration", "3600", "--command", "bus", "--ideal",
                         "--noiseless", "--pace", str(PACE)], tool_env, folder)
    gateways = [Daemon("gateway-1", gateway_args, tool_env, folder)]
    try:
        first_gw = gateways[0]
        follows = _follows(dump, 0)
        assert wait_for(lambda: not (first_gw.alive() and rig.alive()) or follows(), PROCESS_TIMEOUT), (
            f"no active control followed by the rig; {_what_was_seen(dump)}\n{first_gw.report()}\n"
            f"{rig.report()}")
        note("loop closed")
        frames = captured(dump)
        first = next(i for i, f in enumerate(frames) if f.can_id == COMMAND)
        first_gw.proc.send_signal(signal.SIGKILL)
        killed_status = first_gw.proc.wait(timeout=PROCESS_TIMEOUT)
        killed_at = len(captured(dump))
        note("gateway killed")
        assert wait_for(lambda: len(of(captured(dump)[killed_at:], SOLENOID)) >= FRAMES_AFTER_KILL, WAIT), (
            f"the rig stopped sending after the kill; {_what_was_seen(dump, killed_at)}\n{rig.report()}")
        restart_at = len(captured(dump))
        gateways.append(Daemon("gateway-2", gateway_args, tool_env, folder))
        second_gw = gateways[1]
        follows = _follows(dump, restart_at)
        assert wait_for(lambda: not second_gw.alive() or follows(), PROCESS_TIMEOUT), (
            f"the restarted gateway's control was not followed; {_what_was_seen(dump, restart_at)}\n"
            f"{second_gw.report()}\n{rig.report()}")
        note("control resumed")
        frames = captured(dump)
        second = next(i for i, f in enumerate(frames) if i >= restart_at and f.can_id == COMMAND)
        second_gw.stop()
        rig_status = rig.stop()
        # Give candump the frames still queued for it, then stop it.
        time.sleep(1.0)
        dump.stop()
        text = dump.path.read_text()
        note(f"session done in {time.monotonic() - started:.0f} s; rig: {_ticks(_RIG_TICKS, rig.stdout())}; "
             f"restarted gateway: {_ticks(_GW_TICKS, second_gw.stdout())}")
        yield Session(parse(text[: text.rfind("\n") + 1]), first, killed_at, second, rig.stdout(),
                      rig_status, killed_status, second_gw.stdout())
    finally:
        for daemon in (*gateways, rig):
            if daemon.alive():
                daemon.proc.kill()
                daemon.proc.wait()
        dump.stop()


def _ticks(pattern: re.Pattern[str], stdout: str) -> str:
    """A loop's ticks, skipped ticks and work per tick from its summary, for the session's report."""
    m = pattern.search(stdout)
    if m is None:
        return "no summary"
    ticks, skipped, p50, p99, worst = m.groups()
    return (f"{ticks} ticks, {skipped} skipped, work per tick p50 {int(p50) / 1e3:.1f} ms, "
            f"p99 {int(p99) / 1e3:.1f} ms, max {int(worst) / 1e3:.1f} ms of a {1 / PACE:g} ms wall tick")


def test_the_rig_applies_the_tcus_active_commands(session: Session) -> None:
    before = session.frames[session.first:session.killed_at]
    commands = [_command(f) for f in of(before, COMMAND)]
    followed = _followed(before)
    print(f"before the kill: {len(commands)} commands ({sum(s == ACTIVE for s, _ in commands)} active), "
          f"{len(of(before, SOLENOID))} rig frames, {len(followed)} at a commanded current")
    assert ACTIVE in {s for s, _ in commands}
    assert len(followed) >= FOLLOWING
    # The controller acts: the feedforward of 0.8 MPa alone is 0.19 A, never 0 A.
    assert min(c for _, c in commands) > 0.1


def test_a_killed_tcu_sends_the_rig_to_its_safe_state_within_its_bound(session: Session) -> None:
    assert session.killed_status == -signal.SIGKILL
    frames = session.frames
    last_command = max(i for i, f in enumerate(frames[:session.second]) if f.can_id == COMMAND)
    after = [_solenoid(f) for f in of(frames[last_command + 1:session.second], SOLENOID)]
    print(f"after the last command of the killed TCU: {len(after)} rig frames, currents A "
          f"{[round(a, 4) for a, _ in after[:FRAMES_AFTER_KILL]]} ...")
    assert len(after) >= FRAMES_AFTER_KILL
    # Within the bound at the latest, and from then on until the new TCU's first command,
    # 0 A on both valves.
    vented = after[MAX_FRAMES_WITH_COMMAND:]
    assert all(a == 0.0 and b == 0.0 for a, b in vented), vented
    # The rig counts the falls into the safe state and the ticks it spent there: at least
    # this one, and the ticks from the kill to the new TCU's first command (the candump
    # gap in wall time times PACE: the rig's ticks are locked to its paced clock), less
    # those the last two drains of the killed TCU's commands kept fresh (4 each) and a
    # tick for the clocks' offset.
    assert session.rig_status == 0, session.rig_stdout
    m = _RIG_SUMMARY.search(session.rig_stdout)
    assert m, session.rig_stdout
    timeouts, safe_ticks = int(m[1]), int(m[2])
    gap = (frames[session.second].timestamp - frames[last_command].timestamp) * PACE
    print(f"rig: {m[0]}; {gap * 1e3:.0f} ms of simulated time from the last command of the killed TCU "
          f"to the new one's first")
    assert timeouts >= 1
    assert safe_ticks >= round(gap / 1e-3) - 9


def test_a_restarted_tcu_takes_control_again(session: Session) -> None:
    resumed = session.frames[session.second:]
    states = [_command(f)[0] for f in of(resumed, COMMAND)]
    followed = _followed(resumed)
    print(f"after the restart: {len(states)} commands ({states.count(ACTIVE)} active), "
          f"{len(of(resumed, SOLENOID))} rig frames, {len(followed)} at a commanded current")
    assert ACTIVE in states
    # The rig was at 0 A since the kill: a current the new TCU commanded is the command applied.
    assert len(followed) >= FOLLOWING
