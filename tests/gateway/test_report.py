"""Replay report: errors against PS3 after the settling window, per phase, as JSON and a plot."""

from __future__ import annotations

import json
from pathlib import Path

import can
import numpy as np
import pytest

from clutch_gateway.gateway.cli import main
from clutch_gateway.gateway.errors import GatewayError
from clutch_gateway.gateway.replay import ClutchSeries
from clutch_gateway.gateway.report import ErrorStats, clutch_report, read_phases

from .conftest import RigFrames
from .test_replay import _rig_log


def _series() -> ClutchSeries:
    t = np.arange(0.0, 1.0, 0.001)
    ps3 = np.full_like(t, 0.5e6)
    estimate = ps3 + np.where(t < 0.2, 0.3e6, 0.01e6)
    estimate[t > 0.9] = np.nan  # no estimate (init/invalid) at the end
    zeros = np.zeros(t.size, dtype=np.int8)
    return ClutchSeries(t, ps3, ps3 + 0.1e6, estimate, np.full_like(t, 1e3), zeros, zeros)


def test_error_stats_in_mpa() -> None:
    s = ErrorStats.of(np.array([0.03e6, -0.04e6, np.nan]))
    assert s.samples == 2
    assert s.rms == pytest.approx(np.sqrt((0.03**2 + 0.04**2) / 2))
    assert s.max == pytest.approx(0.04) and s.mean_abs == pytest.approx(0.035)


def test_settling_window_and_coverage() -> None:
    rep = clutch_report(_series(), "A", "x", start=0.0, settle=0.2)
    assert rep.estimate.rms == pytest.approx(0.01) and rep.estimate.max == pytest.approx(0.01)
    assert rep.naive_ps4.rms == pytest.approx(0.1)
    assert rep.coverage == pytest.approx(0.7 / 0.8, abs=0.01)
    early = clutch_report(_series(), "A", "x", start=0.0, settle=0.0)
    assert early.estimate.max == pytest.approx(0.3)


def test_phases_break_the_error_down() -> None:
    rep = clutch_report(
        _series(), "A", "x", start=0.0, settle=0.0, phases={"early": (0.0, 0.2), "late": (0.5, 0.6)}
    )
    assert rep.phases["early"][0].rms == pytest.approx(0.3)
    assert rep.phases["late"][0].rms == pytest.approx(0.01)
    assert rep.phases["late"][0].samples == 100


def test_read_phases(tmp_path: Path) -> None:
    good = tmp_path / "s.toml"
    good.write_text("[meta]\nname = 'x'\n[phases]\ntorque = [7.7, 7.94]\ninertia = [7.94, 8.34]\n")
    assert read_phases(good) == {"torque": (7.7, 7.94), "inertia": (7.94, 8.34)}
    bad = tmp_path / "b.toml"
    bad.write_text("[phases]\ntorque = [8.0, 7.0]\n")
    with pytest.raises(GatewayError, match="t0 < t1"):
        read_phases(bad)
    with pytest.raises(GatewayError, match="cannot read phases"):
        read_phases(tmp_path / "absent.toml")


def test_cli_replay_report_and_plot(
    tmp_path: Path,
    rig: RigFrames,
    echo: str,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("CLUTCH_GATEWAY_SETTLE", "0")  # the test log lasts 30 ms
    log = tmp_path / "in.log"
    _rig_log(rig, log)
    phases = tmp_path / "p.toml"
    phases.write_text("[phases]\nall = [100.0, 101.0]\n")
    report, plot = tmp_path / "r.json", tmp_path / "p.png"
    args = [
        "replay",
        str(log),
        "--estimator",
        "echo",
        "--rate",
        "1000",
        "--report",
        str(report),
        "--plot",
        str(plot),
        "--phases",
        str(phases),
        "--compare",
        "echo_b",
    ]
    assert main(args) == 0
    doc = json.loads(report.read_text())
    runs = doc["runs"]
    assert list(runs) == ["A=echo,B=echo", "echo_b"]
    a = runs["A=echo,B=echo"]["clutches"]["A"]
    # The echo estimator *is* PS4, so its error is the naive one, tick for tick.
    assert a["estimate"] == a["naive_ps4"]
    assert a["estimate"]["rms"] == pytest.approx(0.1, abs=1e-3)
    assert a["phases"]["all"]["estimate"]["samples"] > 0
    assert runs["echo_b"]["clutches"]["B"]["estimator"] == "echo_b"
    assert runs["echo_b"]["clutches"]["A"]["estimator"] == "echo"
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "report ->" in capsys.readouterr().out


def test_cli_compare_unknown_estimator(
    tmp_path: Path, rig: RigFrames, echo: str, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "in.log"
    _rig_log(rig, log)
    assert main(["replay", str(log), "--estimator", "echo", "--compare", "nope"]) == 1
    assert "unknown estimator 'nope'" in capsys.readouterr().err


def test_a_log_without_rig_frames_is_a_warning_not_bare_nans(
    tmp_path: Path, echo: str, capsys: pytest.CaptureFixture[str]
) -> None:
    # A log of other traffic replayed to "nan" errors with no word why.
    log = tmp_path / "other.log"
    with can.Logger(str(log)) as writer:
        for k in range(300):
            t = 1 + 1e-3 * k
            writer.on_message_received(can.Message(timestamp=t, arbitration_id=0x7FF, data=bytes(8)))
    report = tmp_path / "r.json"
    assert main(["replay", str(log), "--estimator", "echo", "--report", str(report)]) == 0
    warning = f"warning: {log} holds 300 frames but none of the rig's (RIG_Solenoid, "
    assert warning in capsys.readouterr().err
    runs = json.loads(report.read_text())["runs"]
    assert runs["A=echo,B=echo"]["warnings"][0].startswith(f"{log} holds 300 frames but none of the rig's")


def test_a_clutch_without_error_samples_is_named(
    tmp_path: Path, rig: RigFrames, echo: str, capsys: pytest.CaptureFixture[str]
) -> None:
    # 30 ms of rig traffic: nothing is left after the 0.2 s settling window. The errors
    # are the report's: a replay without --report, --compare or --plot keeps no series.
    log = tmp_path / "in.log"
    _rig_log(rig, log)
    assert main(["replay", str(log), "--estimator", "echo", "--report", str(tmp_path / "r.json")]) == 0
    err = capsys.readouterr().err
    for clutch in "AB":
        assert f"warning: clutch {clutch}: no tick after the 0.2 s settling window has both" in err
