"""The rig's HIL command receiver: E2E, staleness, the safe state and its bound, the return (issue 15)."""

from __future__ import annotations

import threading
from collections.abc import Callable

import can
import cantools
import numpy as np
import pytest

from clutch_gateway.dbc.transmitter import Transmitter
from clutch_gateway.plant.command_input import DEFAULT_TIMEOUT_CYCLES, CommandInput
from clutch_gateway.plant.effects import ALL_EFFECTS
from clutch_gateway.plant.errors import PlantError
from clutch_gateway.plant.frames import RigFramer
from clutch_gateway.plant.parameters import load_parameter_sets
from clutch_gateway.plant.realtime import BroadcastSummary, broadcast
from clutch_gateway.plant.rig import TICK, Rig
from clutch_gateway.plant.scenario import load_scenario
from clutch_gateway.plant.sensors import CHANNEL_INDEX

COMMAND = "TCU_SolenoidCommand"


@pytest.fixture
def tx(db: cantools.database.can.Database) -> Transmitter:
    return Transmitter(db.get_message_by_name(COMMAND))


def frame(tx: Transmitter, a: float, b: float, *, state: int = 1) -> can.Message:
    payload = tx.pack({"CurrentCmdA": a, "CurrentCmdB": b, "ControlStateA": state, "ControlStateB": state})
    return can.Message(arbitration_id=tx.frame_id, is_extended_id=False, data=payload)


def corrupt(msg: can.Message) -> can.Message:
    data = bytearray(msg.data)
    data[3] ^= 0x10
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, data=bytes(data))


def test_a_valid_command_is_applied(db: cantools.database.can.Database, tx: Transmitter) -> None:
    rx = CommandInput(db)
    assert rx.on_frame(frame(tx, 0.15, 0.08), 0.0)
    assert rx.currents(0.0) == pytest.approx((0.15, 0.08), abs=1e-4)
    assert rx.counts().accepted == 1 and rx.counts().safe_ticks == 0


def test_before_the_first_command_the_rig_is_safe(db: cantools.database.can.Database) -> None:
    rx = CommandInput(db)
    assert [rx.currents(k * TICK) for k in range(3)] == [(0.0, 0.0)] * 3
    counts = rx.counts()
    assert counts.safe_ticks == 3 and counts.timeouts == 0


def test_a_missing_command_vents_within_the_bound_and_returns(
    db: cantools.database.can.Database, tx: Transmitter
) -> None:
    rx = CommandInput(db)
    rx.on_frame(frame(tx, 0.2, 0.1), 0.010)
    applied = [rx.currents(0.010 + j * TICK) for j in range(DEFAULT_TIMEOUT_CYCLES + 3)]
    # Held for the timeout's 3 cycles, 0 A from the 4th tick after the last frame on.
    held = DEFAULT_TIMEOUT_CYCLES + 1
    assert applied[:held] == [pytest.approx((0.2, 0.1), abs=1e-4)] * held
    assert applied[held:] == [(0.0, 0.0)] * 2
    assert rx.counts().timeouts == 1 and rx.counts().safe_ticks == 2
    # The first valid frame after it is applied at once.
    rx.on_frame(frame(tx, 0.12, 0.0), 0.020)
    assert rx.currents(0.020) == pytest.approx((0.12, 0.0), abs=1e-4)
    assert rx.counts().timeouts == 1


def test_bad_crc_frames_are_not_applied_and_the_rig_vents_within_the_bound(
    db: cantools.database.can.Database, tx: Transmitter
) -> None:
    rx = CommandInput(db)
    rx.on_frame(frame(tx, 0.2, 0.2), 0.0)
    seen = []
    for k in range(1, 8):
        now = k * TICK
        assert not rx.on_frame(corrupt(frame(tx, 0.3, 0.3)), now)
        seen.append(rx.currents(now))
    # The corrupted 0.3 A never reaches the valves; the last good 0.2 A holds 3 ms, then 0 A.
    assert seen[:3] == [pytest.approx((0.2, 0.2), abs=1e-4)] * 3
    assert seen[3:] == [(0.0, 0.0)] * 4
    counts = rx.counts()
    assert counts.crc_errors == 7 and counts.accepted == 1 and counts.timeouts == 1
    assert rx.on_frame(frame(tx, 0.25, 0.0), 8 * TICK)
    assert rx.currents(8 * TICK) == pytest.approx((0.25, 0.0), abs=1e-4)


def test_a_frozen_counter_is_a_stale_command(db: cantools.database.can.Database, tx: Transmitter) -> None:
    rx = CommandInput(db)
    first = frame(tx, 0.2, 0.0)
    assert rx.on_frame(first, 0.0)
    # The same frame again, counter and all: a sender that stopped updating.
    for k in range(1, 6):
        assert not rx.on_frame(first, k * TICK)
    assert rx.counts().repeated == 5
    assert rx.currents(5 * TICK) == (0.0, 0.0)


def test_a_counter_jump_is_counted_and_the_frame_applied(
    db: cantools.database.can.Database, tx: Transmitter
) -> None:
    rx = CommandInput(db)
    rx.on_frame(frame(tx, 0.1, 0.0), 0.0)
    frame(tx, 0.0, 0.0)  # lost on the bus
    assert rx.on_frame(frame(tx, 0.2, 0.0), 2 * TICK)
    assert rx.counts().counter_jumps == 1
    assert rx.currents(2 * TICK) == pytest.approx((0.2, 0.0), abs=1e-4)


def test_wrong_length_other_ids_and_error_frames(db: cantools.database.can.Database, tx: Transmitter) -> None:
    rx = CommandInput(db)
    good = frame(tx, 0.2, 0.0)
    short = can.Message(arbitration_id=tx.frame_id, is_extended_id=False, data=bytes(good.data[:6]))
    assert not rx.on_frame(short, 0.0)
    assert not rx.on_frame(can.Message(arbitration_id=0x200, is_extended_id=False, data=bytes(8)), 0.0)
    assert not rx.on_frame(can.Message(arbitration_id=tx.frame_id, is_error_frame=True), 0.0)
    counts = rx.counts()
    assert counts.malformed == 1 and counts.frames == 1 and counts.accepted == 0


def test_a_current_beyond_the_driver_is_clamped_and_counted(
    db: cantools.database.can.Database, tx: Transmitter
) -> None:
    rx = CommandInput(db)
    rx.on_frame(frame(tx, 5.0, 0.1), 0.0)
    assert rx.currents(0.0) == pytest.approx((2.0, 0.1), abs=1e-4)
    assert rx.counts().clamped == 1


def test_a_timeout_below_one_cycle_is_refused(db: cantools.database.can.Database) -> None:
    with pytest.raises(PlantError, match="at least 1 cycle"):
        CommandInput(db, timeout_cycles=0)


#: The rig without its solenoid driver: the current it reports is then the one it applies,
#: which is what these tests judge (with the driver, the coil follows it after its dead time
#: and lag, tests/plant/test_valve_realism.py).
APPLIED = ALL_EFFECTS - {"driver"}


def test_the_rig_applies_currents_given_from_outside(db: cantools.database.can.Database) -> None:
    # The scenario holds both valves at 0 A; the block's currents replace them, nothing else.
    params = load_parameter_sets()
    rig = Rig(load_scenario("step"), params, seed=3, effects=APPLIED)
    currents = np.column_stack((np.full(200, 0.3), np.zeros(200)))
    block = rig.run(200, currents)
    assert np.all(block.truth[:, CHANNEL_INDEX["current_a"]] == 0.3)
    assert block.truth[-1, CHANNEL_INDEX["ps3_a"]] > 1.0e5
    same = Rig(load_scenario("step"), params, seed=3, effects=APPLIED).run(200)
    assert np.array_equal(block.commands[:, 2:], same.commands[:, 2:])
    assert same.truth[-1, CHANNEL_INDEX["ps3_a"]] < 1.0e4


def _broadcast_with_tcu(
    db: cantools.database.can.Database, duration: float, command_for: Callable[[int], can.Message | None]
) -> tuple[BroadcastSummary, list[float]]:
    """``clutch-plant run --command bus`` for ``duration`` s on an injected clock, with a TCU on
    the same virtual bus sending ``command_for(n)`` in the rig's n-th wait (None: nothing);
    the summary and the CurrentA of every RIG_Solenoid frame the rig sent."""
    channel = f"hil-{threading.get_ident()}-{duration}"
    rig_bus = can.Bus(interface="virtual", channel=channel)
    tcu = can.Bus(interface="virtual", channel=channel)
    t = [0.0]
    waits = [0]

    def clock() -> float:
        t[0] += 1e-6
        return t[0]

    def sleep(seconds: float) -> None:
        # The TCU's 1 ms command, sent while the rig waits for its deadline.
        t[0] += seconds
        msg = command_for(waits[0])
        waits[0] += 1
        if msg is not None:
            tcu.send(msg)

    try:
        rig = Rig(load_scenario("step"), load_parameter_sets(), seed=0, noiseless=True, effects=APPLIED)
        summary = broadcast(
            rig, RigFramer(db), rig_bus, duration, clock=clock, sleep=sleep, command=CommandInput(db)
        )
        solenoid = db.get_message_by_name("RIG_Solenoid")
        currents = []
        while (msg := tcu.recv(timeout=0)) is not None:
            if msg.arbitration_id == solenoid.frame_id:
                currents.append(solenoid.decode(msg.data)["CurrentA"])
    finally:
        rig_bus.shutdown()
        tcu.shutdown()
    return summary, currents


def test_broadcast_in_hil_mode_applies_the_bus_command(
    db: cantools.database.can.Database, tx: Transmitter
) -> None:
    # A TCU sends 0.3 A on clutch A for the first 100 ms, then falls silent; the rig's
    # RIG_Solenoid reports what it applied.
    summary, currents = _broadcast_with_tcu(db, 0.2, lambda n: frame(tx, 0.3, 0.0) if n < 100 else None)
    assert summary.commands is not None and summary.commands.accepted == 100
    # The measured current (a transducer's offset and resolution on it).
    assert max(currents) == pytest.approx(0.3, abs=5e-3)
    # The rig went safe once, within the bound after the last command, and stayed at 0 A.
    assert summary.commands.timeouts == 1
    on = [c > 0.15 for c in currents]
    last_on = max(i for i, c in enumerate(on) if c)
    assert not any(on[last_on + 1 :]) and max(currents[last_on + 1 :]) < 5e-3
    assert 100 <= last_on <= 100 + DEFAULT_TIMEOUT_CYCLES + 1


def test_clutch_plant_run_command_bus_reports_the_safe_state(capsys: pytest.CaptureFixture[str]) -> None:
    from clutch_gateway.plant.cli import main

    # No TCU on the bus: the rig stays in its safe state for the whole run, and says so.
    args = ["run", "--interface", "virtual", "--channel", "hil-cli", "--scenario", "step"]
    assert main([*args, "--duration", "0.05", "--command", "bus"]) == 0
    out = capsys.readouterr().out
    assert "command frames 0, applied 0" in out and "safe state entered 0 times, 50 ticks at 0 A" in out


def test_broadcast_vents_on_bad_crc_commands_and_returns(
    db: cantools.database.can.Database, tx: Transmitter
) -> None:
    # 50 good commands of 0.25 A, 20 with a bad CRC (asking 0.3 A), then good ones again.
    summary, currents = _broadcast_with_tcu(
        db, 0.12, lambda n: corrupt(frame(tx, 0.3, 0.0)) if 50 <= n < 70 else frame(tx, 0.25, 0.0)
    )
    assert summary.commands is not None
    assert summary.commands.crc_errors == 20 and summary.commands.timeouts == 1
    # Never the corrupted 0.3 A; 0 A from 4 ticks after the last good frame to the next good one.
    assert max(currents) < 0.27
    off = [i for i, c in enumerate(currents) if c < 5e-3 and i > 10]
    assert off and off == list(range(off[0], off[-1] + 1))
    assert 50 < off[0] <= 50 + DEFAULT_TIMEOUT_CYCLES + 2
    assert len(off) == 20 - DEFAULT_TIMEOUT_CYCLES
    assert currents[off[-1] + 1] == pytest.approx(0.25, abs=5e-3)
