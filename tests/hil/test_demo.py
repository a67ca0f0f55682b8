"""The embedded default: rig and gateway in one process on the virtual bus, capture, report, plot."""

from __future__ import annotations

import io
import json
from pathlib import Path

import can

from gateway.cli import main
from hil.demo import DemoSettings, run_demo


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
