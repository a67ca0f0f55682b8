"""``clutch-gateway demo`` as a user meets it: bad settings refused up front, Ctrl-C a clean stop."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import can
import pytest

from clutch_gateway.dbc import load_database
from clutch_gateway.gateway.cli import main
from clutch_gateway.hil import demo as demo_module
from clutch_gateway.plant.scenario import Scenario

_STATUS = load_database().get_message_by_name("TCU_GatewayStatus")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--scenario", "foo"], "unknown scenario 'foo'; known: "),
        (["--duration", "0"], "--duration must be a number of seconds from 0.001 (one tick)"),
        (["--duration", "-3"], "--duration must be a number of seconds from 0.001 (one tick)"),
        (["--duration", "nan"], "--duration must be a number of seconds"),
        (["--duration", "inf"], "--duration must be a number of seconds"),
        (["--mismatch", "2"], "--mismatch: mismatch fraction must lie in [0, "),
        (["--seed", "-1"], "--seed must be >= 0, got -1"),
        (["--estimator", "A=iss"], "estimator.A: 'iss' cannot serve clutch A"),
        (["--fault", "drop:RIG_Nothing@0.1"], "fault 'drop:RIG_Nothing@0.1'"),
        (["--fault", "drop:RIG_Speeds@5"], "starts at or after the end of the run (1 s)"),
    ],
    ids=lambda v: " ".join(v) if isinstance(v, list) else "",
)
def test_unusable_settings_give_one_error_line_before_anything_is_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    out = tmp_path / "out"
    assert main(["demo", "--duration", "1", "--out", str(out), *args]) == 1
    captured = capsys.readouterr()
    assert captured.err.startswith("error: ") and captured.err.count("\n") == 1, captured.err
    assert message in captured.err, captured.err
    assert captured.out == ""
    assert not out.exists()


def test_an_out_that_is_a_file_is_refused_and_left_alone(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    taken = tmp_path / "notes.txt"
    taken.write_text("mine\n")
    assert main(["demo", "--duration", "1", "--out", str(taken)]) == 1
    err = capsys.readouterr().err
    assert err == f"error: --out {taken}: exists and is not a directory\n"
    assert taken.read_text() == "mine\n"


def test_an_out_under_a_file_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "f").write_text("")
    assert main(["demo", "--duration", "1", "--out", str(tmp_path / "f" / "sub")]) == 1
    assert "cannot be created" in capsys.readouterr().err


def test_ctrl_c_stops_the_demo_with_130_and_keeps_the_capture_closed(tmp_path: Path) -> None:
    command = ["demo", "--duration", "600", "--scenario", "step", "--out", str(tmp_path)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "clutch_gateway.gateway", *command],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        header = proc.stdout.readline()
        assert "PS3 A" in header, header
        # The first row is printed after the first tick ran: the loop has started.
        first = proc.stdout.readline()
        assert first.split("|")[0].strip() == "0.000", first
        proc.send_signal(signal.SIGINT)
        rest, err = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    (line,) = err.splitlines()
    capture = tmp_path / "demo.log"
    assert line.startswith("interrupted at demo time "), line
    assert " s of 600 s; " in line
    assert f"kept (closed, readable): {capture}; report.json and plot.png not written" in line
    reached = float(line.split("demo time ")[1].split(" s of")[0])
    with can.LogReader(str(capture)) as reader:
        frames = list(reader)
    # The capture ends with the gateway's last status frame, stopping, at the deadline after
    # the last tick that ran, the one named (exactly one tick later: a tolerance of one tick
    # failed on float rounding).
    assert frames[-1].arbitration_id == _STATUS.frame_id
    assert _STATUS.decode(frames[-1].data)["State"] == "stopping"
    assert frames[-1].timestamp == pytest.approx(reached + 1e-3, abs=1e-6)
    assert "gateway loop:" not in rest
    assert not (tmp_path / "report.json").exists()


def test_ctrl_c_while_the_rig_is_built_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    real = demo_module.load_scenario

    def interrupted_while_loading(name: str) -> Scenario:
        signal.raise_signal(signal.SIGINT)
        return real(name)

    monkeypatch.setattr(demo_module, "load_scenario", interrupted_while_loading)
    out = tmp_path / "out"
    assert main(["demo", "--duration", "1", "--scenario", "step", "--out", str(out)]) == 130
    assert capsys.readouterr().err == "interrupted before the live run started; nothing written\n"
    assert not out.exists()
    # The default handler is back: the demo's own was for the demo only.
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
