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

The guest (conftest.py) is 15-40x slower than the host: the rig sends a tick every second
or so (every ten under load), simulating the ticks between unsent, and the gateway's
inputs would time out between two rig frames. Choices made for it:

* The rig runs ``--ideal --noiseless``: its ``RIG_Solenoid`` current is then the current
  it applies (the default rig reports the coil's, which lags the driver), to the frame's
  resolution.
* The gateway runs the plain-Python ``valve`` estimator at 100 Hz (test_gateway_vcan.py
  says why) with ``CLUTCH_GATEWAY_TIMEOUT_PERIODS`` at 600 000 (600 s for a 1 ms frame), so
  that its estimate stays ``ok`` between the guest's rig frames (80 s apart under load) and
  the controller acts on it (state ``active``), as it would at the rig's real rate with the default 5 periods.
  Until it has seen a ``RIG_Speeds`` frame, which the rig sends with its ticks at multiples
  of 10 ms only (one sent tick in ten, in the guest), the estimate is ``degraded`` and the
  controller holds: the waits are for ``active``.
* Its trajectory holds clutch A at 0.8 MPa for an hour, so that control is on whenever a
  gateway runs, the restarted one from its first tick.

Bounds are in frames and ticks, which the guest's slowness does not change; every wait
polls, with a deadline far beyond what it needs.
"""

from __future__ import annotations

import re
import signal
import time
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

from clutch_gateway.dbc import load_database

from .test_gateway_vcan import PROCESS_TIMEOUT, Daemon, Frame, captured, note, of, parse, wait_for

CHANNEL = "vcan0"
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
#: Inputs time out after this many DBC periods (module docstring).
TIMEOUT_PERIODS = 600000
#: Rig frames after the last command that may still carry it (module docstring): 2 + 3.
MAX_FRAMES_WITH_COMMAND = 5
#: Rig frames to see after the kill: past the bound, and one more at 0 A.
FRAMES_AFTER_KILL = MAX_FRAMES_WITH_COMMAND + 2
#: Rig frames at a commanded current to see, before the kill and after the restart.
FOLLOWING = 2
#: The rig's current sense resolution and the command's, A: equal values within this.
CURRENT_TOLERANCE = 5e-3
#: Longest wait for the rig's frames: one per 10-80 s in the guest under load, and the
#: estimate is ok only once a RIG_Speeds frame came (one rig frame in ten).
WAIT = 1500.0

_RIG_SUMMARY = re.compile(r"safe state entered (\d+) times, (\d+) ticks at 0 A")


def _solenoid(f: Frame) -> tuple[float, float]:
    v = _DB.decode_message(f.can_id, f.data, decode_choices=False)
    return float(v["CurrentA"]), float(v["CurrentB"])


def _command(f: Frame) -> tuple[int, float]:
    v = _DB.decode_message(f.can_id, f.data, decode_choices=False)
    return int(v["ControlStateA"]), float(v["CurrentCmdA"])


def _followed(frames: list[Frame]) -> list[float]:
    """The rig's current A in each of its frames that comes after an active command and
    equals (to the resolution) a command current sent before it, nonzero: the command applied."""
    out = []
    sent: list[float] = []
    active = False
    for f in frames:
        if f.can_id == COMMAND:
            state, current = _command(f)
            active = active or state == ACTIVE
            sent.append(current)
        elif f.can_id == SOLENOID and active:
            rig = _solenoid(f)[0]
            if rig > 0.1 and any(abs(rig - c) <= CURRENT_TOLERANCE for c in sent[-200:]):
                out.append(rig)
    return out


def _active_and_followed(dump, start: int) -> bool:  # type: ignore[no-untyped-def]
    """Whether, after capture index ``start``, the TCU commands in state active and the rig
    has sent :data:`FOLLOWING` frames at its commanded current."""
    return len(_followed(captured(dump)[start:])) >= FOLLOWING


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


@pytest.fixture(scope="module")
def session(tools, tool_env, start_candump, tmp_path_factory: pytest.TempPathFactory  # type: ignore[no-untyped-def]
            ) -> Iterator[Session]:
    folder = tmp_path_factory.mktemp("closed-loop")
    trajectory = folder / "hold-a.toml"
    trajectory.write_text(TRAJECTORY)
    env = {**tool_env, "CLUTCH_GATEWAY_TIMEOUT_PERIODS": str(TIMEOUT_PERIODS)}
    gateway_args = [tools.clutch_gateway, "run", "--interface", "socketcan", "--channel", CHANNEL,
                    "--estimator", "valve", "--rate", "100", "--control", str(trajectory)]
    dump = start_candump("closed-loop", FILTER)
    rig = Daemon("rig", [tools.clutch_plant, "run", "--interface", "socketcan", "--channel", CHANNEL,
                         "--scenario", "step", "--duration", "3600", "--command", "bus", "--ideal",
                         "--noiseless"], tool_env, folder)
    gateways: list[Daemon] = []
    try:
        assert wait_for(lambda: not rig.alive() or bool(of(captured(dump), SOLENOID)), PROCESS_TIMEOUT), (
            f"the rig sent nothing\n{rig.report()}")
        assert rig.alive(), rig.report()
        note("rig running")
        gateways.append(Daemon("gateway-1", gateway_args, env, folder))
        first_gw = gateways[0]
        assert wait_for(lambda: not first_gw.alive() or _active_and_followed(dump, 0), WAIT), (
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
        gateways.append(Daemon("gateway-2", gateway_args, env, folder))
        second_gw = gateways[1]
        assert wait_for(lambda: not second_gw.alive() or _active_and_followed(dump, restart_at), WAIT), (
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
        yield Session(parse(text[: text.rfind("\n") + 1]), first, killed_at, second, rig.stdout(),
                      rig_status, killed_status)
    finally:
        for daemon in (*gateways, rig):
            if daemon.alive():
                daemon.proc.kill()
                daemon.proc.wait()
        dump.stop()


def test_the_rig_applies_the_tcus_active_commands(session: Session) -> None:
    before = session.frames[session.first:session.killed_at]
    commands = [_command(f) for f in of(before, COMMAND)]
    followed = _followed(before)
    print(f"before the kill: {len(commands)} commands ({sum(s == ACTIVE for s, _ in commands)} active), "
          f"{len(of(before, SOLENOID))} rig frames, {len(followed)} at a commanded current {followed}")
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
    # this one, and the ticks from the kill to the new TCU's first command (at the rig's
    # 1 ms tick, locked to the wall clock), less those the last two drains of the killed
    # TCU's commands kept fresh (4 each) and a tick for the clocks' offset.
    assert session.rig_status == 0, session.rig_stdout
    m = _RIG_SUMMARY.search(session.rig_stdout)
    assert m, session.rig_stdout
    timeouts, safe_ticks = int(m[1]), int(m[2])
    gap = frames[session.second].timestamp - frames[last_command].timestamp
    print(f"rig: {m[0]}; {gap:.1f} s from the last command of the killed TCU to the new one's first")
    assert timeouts >= 1
    assert safe_ticks >= round(gap / 1e-3) - 9


def test_a_restarted_tcu_takes_control_again(session: Session) -> None:
    resumed = session.frames[session.second:]
    states = [_command(f)[0] for f in of(resumed, COMMAND)]
    followed = _followed(resumed)
    print(f"after the restart: {len(states)} commands ({states.count(ACTIVE)} active), "
          f"{len(of(resumed, SOLENOID))} rig frames, {len(followed)} at a commanded current {followed}")
    assert ACTIVE in states
    # The rig was at 0 A since the kill: a current the new TCU commanded is the command applied.
    assert len(followed) >= FOLLOWING
