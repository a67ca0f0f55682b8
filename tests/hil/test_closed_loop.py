"""The demo's closed loop on the virtual bus: the TCU tracks its trajectory on the estimate (issue 15).

The loop runs on an injected clock (:class:`FakeTime`), so nothing here depends on the
machine's speed: a stall is one the test asks for.
"""

from __future__ import annotations

import json
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from clutch_gateway.gateway.cli import main
from clutch_gateway.hil.demo import DemoResult, DemoSettings, prepare, run_demo
from clutch_gateway.plant.effects import ALL_EFFECTS, IDEAL

from .fake_time import FakeTime

TICK = 1e-3


def _decoded(db: cantools.database.can.Database, capture: Path, name: str) -> dict[int, dict[str, float]]:
    """Tick -> decoded values of every frame of ``name`` in the capture."""
    msg = db.get_message_by_name(name)
    out = {}
    with can.LogReader(str(capture)) as reader:
        for m in reader:
            if m.arbitration_id == msg.frame_id:
                out[round(m.timestamp / TICK)] = msg.decode(bytes(m.data), decode_choices=False)
    return out


@pytest.fixture(scope="module")
def tracked(tmp_path_factory: pytest.TempPathFactory) -> DemoResult:
    """Clutch A engaged and held along engage-disengage, on time; PS4 A loses 20 frames at 0.9 s."""
    fake = FakeTime()
    # The controller's mechanics on the ideal rig; its figures on the default rig, whose
    # valve the TCU's calibration knows less well, are docs/control.md's.
    settings = DemoSettings(
        duration=1.2,
        out_dir=tmp_path_factory.mktemp("closed"),
        scenario="step",
        control="engage-disengage",
        faults=("drop:RIG_PressuresA@0.9x20",),
        effects=IDEAL,
    )
    return run_demo(settings, clock=fake.clock, sleep=fake.sleep)


def test_the_loop_tracks_the_target_on_the_estimate(tracked: DemoResult) -> None:
    assert tracked.overruns == 0
    assert tracked.control is not None
    a = tracked.control["A"]
    # The paper's criterion for the estimate during tracking, and the tracking itself.
    assert a["estimate"]["max"] < 0.1
    assert a["phases"]["hold"]["tracking"]["rms"] < 0.02
    assert a["phases"]["ramp"]["tracking"]["max"] < 0.1
    assert a["fill_overshoot"] is not None and 0.0 < a["fill_overshoot"] < 0.2


def test_the_capture_replays_to_the_same_commands_and_estimates(tracked: DemoResult) -> None:
    assert tracked.live_vs_replay_commands is not None
    # Live decoded from the capture against the replay's controller: the frame's rounding.
    assert max(tracked.live_vs_replay_commands.values()) <= 5e-5 + 1e-12
    assert max(tracked.live_vs_replay.values()) <= 5e-5 + 1e-12


def test_the_rig_applies_the_command(tracked: DemoResult, db: cantools.database.can.Database) -> None:
    commands = _decoded(db, tracked.capture, "TCU_SolenoidCommand")
    solenoid = _decoded(db, tracked.capture, "RIG_Solenoid")
    assert tracked.commands is not None and tracked.commands.accepted == len(commands) == 1200
    # The command of tick k is applied from tick k + 1 on, and RIG_Solenoid measures it.
    diffs = [
        abs(solenoid[k + 1]["CurrentA"] - c["CurrentCmdA"]) for k, c in commands.items() if k + 1 in solenoid
    ]
    assert np.median(diffs) < 5e-3
    assert max(c["CurrentCmdA"] for c in commands.values()) == pytest.approx(0.3)


def test_an_estimate_not_ok_makes_the_controller_hold(
    tracked: DemoResult, db: cantools.database.can.Database
) -> None:
    commands = _decoded(db, tracked.capture, "TCU_SolenoidCommand")
    estimates = _decoded(db, tracked.capture, "TCU_EstimateA")
    held = [k for k, c in commands.items() if c["ControlStateA"] == 2]
    not_ok = [k for k, e in estimates.items() if 0.3 <= k * TICK < 1.2 and e["Status"] != 1]
    # The 20 PS4 frames lost at 0.9 s: the input goes stale and the estimate degraded.
    assert not_ok and set(not_ok) == set(held)
    # Held on the 0.8 MPa hold: the feedforward and the frozen integral, a constant current.
    assert len({round(commands[k]["CurrentCmdA"], 4) for k in held}) == 1
    doc = json.loads(tracked.report.read_text())
    assert doc["control"]["clutches"]["A"]["ticks_hold"] == len(held)


def test_a_stalled_tcu_sends_the_rig_to_its_safe_state_and_back(
    tmp_path: Path, db: cantools.database.can.Database
) -> None:
    # 20 ms lost in the loop's 500th wait, on the hold at 0.8 MPa: the gateway's ticks are
    # run late and unsent, so no command reaches the rig for 20 ms.
    fake = FakeTime(stalls={500: 0.020})
    result = run_demo(
        # Without the solenoid driver the current the rig reports is the one it applies.
        DemoSettings(duration=0.6, out_dir=tmp_path, scenario="step", control="engage-disengage",
                     effects=ALL_EFFECTS - {"driver"}),
        clock=fake.clock,
        sleep=fake.sleep,
    )
    assert result.overruns >= 19
    assert result.commands is not None and result.commands.timeouts == 1
    commands = _decoded(db, result.capture, "TCU_SolenoidCommand")
    solenoid = _decoded(db, result.capture, "RIG_Solenoid")
    last = max(k for k in commands if k < 510)
    resumed = min(k for k in commands if k > last)
    assert resumed - last > 4
    # The rig's first tick sent after the stall was simulated at 0 A; the first after the
    # command is back applies it again.
    after = min(k for k in solenoid if k > last + 4)
    assert solenoid[after]["CurrentA"] < 5e-3
    assert solenoid[resumed + 1]["CurrentA"] == pytest.approx(commands[resumed]["CurrentCmdA"], abs=5e-3)
    assert commands[last]["CurrentCmdA"] > 0.1


def test_demo_control_on_the_command_line(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    figure = tmp_path / "fig12.png"
    argv = ["demo", "--duration", "0.3", "--out", str(tmp_path), "--control", "engage-disengage",
            "--plot", str(figure)]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "clutch A: estimate vs PS3" in out and "overshoot at the end of the fill" in out
    assert "rig: command frames" in out
    # The tracking figure (Fig. 12), said where it went.
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"tracking figure (Fig. 12) -> {figure}" in out
    doc = json.loads((tmp_path / "report.json").read_text())
    assert doc["control"]["trajectory"] == "engage-disengage"
    assert doc["live"]["scenario"] == "step"


def test_replay_control_reports_what_the_demo_did(tracked: DemoResult, tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    report = tmp_path / "r.json"
    status = main(["replay", str(tracked.capture), "--control", "engage-disengage", "--report", str(report)])
    assert status == 0
    assert "clutch A: estimate vs PS3" in capsys.readouterr().out
    doc = json.loads(report.read_text())
    assert tracked.control is not None
    assert doc["control"]["clutches"]["A"] == tracked.control["A"]


@pytest.mark.parametrize(
    ("control", "name", "message"),
    [
        (False, "fig12.png", "the tracking figure needs --control TRAJECTORY"),
        (True, "fig12.nope", "matplotlib writes no '.nope' images"),
        (True, "missing/fig12.png", "no such directory"),
    ],
)
def test_demo_refuses_a_tracking_figure_it_could_not_draw(  # type: ignore[no-untyped-def]
    tmp_path: Path, capsys, control: bool, name: str, message: str
) -> None:
    figure, out = tmp_path / name, tmp_path / "out"
    argv = ["demo", "--duration", "0.3", "--out", str(out), "--plot", str(figure)]
    assert main(argv + (["--control", "engage-disengage"] if control else [])) == 1
    err = capsys.readouterr().err
    assert f"error: --plot {figure}" in err and message in err
    # Refused before anything ran: no capture.
    assert not out.exists()


def test_the_loop_hands_every_rig_block_to_its_observer(tmp_path: Path) -> None:
    # 30 ms lost in the 50th wait: the stall's ticks come as one block, simulated unsent.
    fake = FakeTime(stalls={50: 0.030})
    demo = prepare(DemoSettings(duration=0.2, out_dir=tmp_path, scenario="shift-1-2", effects=IDEAL))
    blocks: list[tuple[np.ndarray, float]] = []
    live = demo.run_live(None, fake.clock, fake.sleep, on_block=lambda b: blocks.append(
        (b.ticks.copy(), demo.rig.shaft_torque())))
    ticks = np.concatenate([t for t, _ in blocks])
    assert live.overruns >= 29
    # Every tick once, in order, whatever the loop skipped; the stall's ticks in one block.
    assert ticks.tolist() == list(range(200))
    assert max(len(t) for t, _ in blocks) >= 29
    # At rest with the brake on, in 1st gear: the output torque the rig reads out is the
    # drive-idle creep's, small and finite.
    assert all(np.isfinite(torque) and abs(torque) < 2000.0 for _, torque in blocks)
