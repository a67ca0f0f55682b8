"""The embedded default: rig and gateway in one process on the virtual bus, capture, report, plot."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import can

from clutch_gateway.gateway.cli import main
from clutch_gateway.hil.demo import DemoSettings, run_demo


def test_demo_writes_capture_report_and_plot(tmp_path: Path) -> None:
    out = io.StringIO()
    result = run_demo(
        DemoSettings(duration=0.6, out_dir=tmp_path, scenario="step", print_period=0.2), out=out
    )
    assert result.ticks == 600
    lines = out.getvalue().splitlines()
    assert "PS3 A" in lines[0] and len(lines) >= 2
    with can.LogReader(str(result.capture)) as reader:
        ids = {m.arbitration_id for m in reader}
    assert {0x100, 0x110, 0x111, 0x120, 0x200, 0x201, 0x210} <= ids
    doc = json.loads(result.report.read_text())
    assert set(doc["runs"]["demo"]["clutches"]) == {"A", "B"}
    assert result.plot.read_bytes()[:4] == b"\x89PNG"
    assert set(result.live_vs_replay) == {"A", "B"}


def test_clutch_gateway_demo_finds_the_rig_through_its_entry_point(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["demo", "--duration", "0.3", "--out", str(tmp_path), "--scenario", "step"]) == 0
    out = capsys.readouterr().out
    assert "gateway loop: 300 ticks" in out
    assert (tmp_path / "demo.log").is_file()


def test_demo_faults_are_counted_live_and_in_the_replay_of_its_capture(tmp_path: Path) -> None:
    faults = ("crc:RIG_PressuresA@0.2x2", "counter-jump:RIG_Solenoid=3@0.3", "dlc:RIG_PressuresB=6@0.4")
    result = run_demo(DemoSettings(duration=0.6, out_dir=tmp_path, scenario="step", faults=faults))
    injected = {c.fault.text: c.count for c in result.faults}
    assert list(injected) == list(faults)
    crc, jump, dlc = injected.values()
    # A skipped tick is neither framed nor faulted: whatever was injected was sent.
    assert 1 <= crc <= 2 and jump in (0, 1) and dlc in (0, 1)
    for counts in (result.counts.inputs, result.replayed.counts.inputs):
        assert counts.crc_errors == crc
        assert counts.malformed == dlc
        # The frame after a lost one steps its counter by 2; a jump is one bad step.
        assert counts.counter_errors == 1 + jump + dlc


def test_demo_rejects_a_bad_fault_with_one_error_line(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    status = main(["demo", "--duration", "0.3", "--out", str(tmp_path), "--fault", "dorp:RIG_Speeds@0.1"])
    assert status == 1
    err = capsys.readouterr().err
    assert err.startswith("error: fault 'dorp:RIG_Speeds@0.1': unknown kind 'dorp'"), err
    late = ["demo", "--duration", "0.3", "--out", str(tmp_path), "--fault", "drop:RIG_Speeds@1"]
    assert main(late) == 1
    assert "starts at or after the end of the run (0.3 s)" in capsys.readouterr().err


LOOP_PROBE = '''
import gc, sys
from pathlib import Path
from numba.core.registry import CPUDispatcher
from clutch_gateway.hil.demo import Demo, DemoSettings

def loaded():
    """Compiled functions loaded (or compiled) so far, over every module of the project."""
    return sum(len(d.overloads) for name, m in list(sys.modules.items()) if name.startswith("clutch_gateway.")
               for d in vars(m).values() if isinstance(d, CPUDispatcher))

class Clock:
    # The freeze count walks the frozen objects: read once a tick, in its wait.
    def __init__(self):
        self.t, self.frozen = 0.0, []
    def __call__(self):
        self.t += 1e-6
        return self.t
    def sleep(self, s):
        self.frozen.append(gc.get_freeze_count())
        self.t += s

demo = Demo(DemoSettings(duration=0.05, out_dir=Path(sys.argv[1]), scenario="step"))
demo.warm_up()
before, clock = loaded(), Clock()
demo.run_live(None, clock, clock.sleep)
print(before, loaded(), min(clock.frozen), gc.get_freeze_count())
'''


def test_the_loop_starts_with_its_compiled_code_loaded_and_start_up_frozen(tmp_path: Path) -> None:
    # A process of its own: in this one, earlier tests have loaded the compiled code already.
    out = subprocess.run(
        [sys.executable, "-c", LOOP_PROBE, str(tmp_path)],
        capture_output=True,
        text=True,
        check=True,
        timeout=600,
    )
    before, after, frozen_in_loop, frozen_after = map(int, out.stdout.split())
    # The warm-up loaded every compiled function the loop calls: none at its first deadlines.
    assert before > 0 and after == before
    assert frozen_in_loop > 1000 and frozen_after == 0
