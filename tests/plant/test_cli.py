"""``clutch-plant``: listing, recording, and one-line errors with a non-zero exit."""

from __future__ import annotations

import importlib.util
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from importlib.metadata import version
from pathlib import Path
from typing import Any

import can
import pytest

from clutch_gateway.plant.cli import main


def _error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("error: ")
    return err[0]


def test_scenarios_lists_the_shipped_ones(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    for name in ("step", "sine", "shift-1-2"):
        assert any(line.split()[0] == name for line in out.splitlines())


def test_params_lists_sources(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["params"]) == 0
    out = capsys.readouterr().out
    assert "line_pressure" in out and "[S]" in out


def test_record_writes_a_log_and_reports_speed(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "s.blf"
    assert main(["record", "--scenario", "step", "--duration", "0.05", "--out", str(out)]) == 0
    assert "x real time" in capsys.readouterr().out
    with can.LogReader(str(out)) as reader:
        assert sum(1 for _ in reader) == 3 * 50 + 5


def test_unknown_scenario(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["record", "--scenario", "nope", "--out", str(tmp_path / "x.log")]) == 1
    assert "unknown scenario 'nope'" in _error_line(capsys)


def test_unreadable_parameter_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = [
        "record",
        "--scenario",
        "step",
        "--out",
        str(tmp_path / "x.log"),
        "--params",
        str(tmp_path / "no.toml"),
    ]
    assert main(args) == 1
    assert "cannot read parameter file" in _error_line(capsys)


def test_parameter_out_of_physical_range(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from clutch_gateway.plant.parameters import default_parameters

    shipped = default_parameters("sensors")
    text = (Path(sys.modules["clutch_gateway.plant"].__file__).parent / "params" / "sensors.toml").read_text()  # type: ignore[arg-type]
    assert shipped.scalar("ps4_noise") == 3.0e3
    bad = tmp_path / "sensors.toml"
    bad.write_text(text.replace("value = 3.0e3", "value = -3.0e3", 1))
    assert main(["record", "--scenario", "step", "--out", str(tmp_path / "x.log"), "--params", str(bad)]) == 1
    assert "outside its physical range" in _error_line(capsys)


@pytest.mark.parametrize("name", ["x.unknownformat", "no/such/dir/x.log", "."])
def test_output_that_cannot_be_written(tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str) -> None:
    out = tmp_path / name
    assert main(["record", "--scenario", "step", "--duration", "0.01", "--out", str(out)]) == 1
    assert "cannot write" in _error_line(capsys)


def test_bad_mismatch(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["record", "--scenario", "step", "--out", str(tmp_path / "x.log"), "--mismatch", "0.9"]
    assert main(args) == 1
    assert "mismatch fraction" in _error_line(capsys)


def test_python_dash_m_plant_runs() -> None:
    run = subprocess.run(
        [sys.executable, "-m", "clutch_gateway.plant", "scenarios"],
        capture_output=True, text=True, check=False, timeout=120,
    )
    assert run.returncode == 0, run.stderr
    assert "shift-1-2" in run.stdout


def test_run_on_a_virtual_bus_exits_cleanly() -> None:
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "clutch_gateway.plant",
            "run",
            "--interface",
            "virtual",
            "--channel",
            "cli-test",
            "--scenario",
            "step",
            "--duration",
            "0.2",
        ],
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    m = re.search(r"sent (\d+) frames in (\d+) ticks; skipped ticks (\d+); send errors (\d+)", run.stdout)
    assert m, run.stdout
    sent, ticks, skipped, errors = map(int, m.groups())
    assert ticks == 200 and errors == 0
    assert 3 * (ticks - skipped) <= sent <= 3 * ticks + ticks // 10


def _plant(*args: str, **kwargs: Any) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "clutch_gateway.plant", *args], text=True, **kwargs)


def _wait_for_data(path: Path, size: int, proc: subprocess.Popen[str]) -> None:
    """Wait (polling, with a generous guard) until ``path`` holds more than ``size`` bytes."""
    for _ in range(6000):
        if path.is_file() and path.stat().st_size > size:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    proc.kill()
    pytest.fail(f"{path} never grew past {size} bytes")


def test_ctrl_c_in_record_keeps_a_readable_log_and_says_where_it_stopped(tmp_path: Path) -> None:
    out = tmp_path / "long.blf"
    proc = _plant(
        "record", "--scenario", "step", "--duration", "600", "--out", str(out),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    _wait_for_data(out, 144, proc)  # the BLF header, then the first container of frames
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 130, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    m = re.fullmatch(
        r"warning: interrupted at scenario time ([\d.]+) s \(log time [\d.]+ s\): partial output kept in "
        r"(\S+) \((\d+) frames, closed and complete\)",
        lines[0],
    )
    assert m, lines[0]
    assert m.group(2) == str(out)
    reached, frames = float(m.group(1)), int(m.group(3))
    assert 0 < reached < 600
    with can.LogReader(str(out)) as reader:
        assert sum(1 for _ in reader) == frames
    assert f"{frames} frames -> {out}" in stdout


def test_a_closed_stdout_ends_quietly_after_the_log_is_written(tmp_path: Path) -> None:
    out = tmp_path / "x.log"
    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader is gone before anything is printed (| head -0)
    proc = _plant(
        "record", "--scenario", "step", "--duration", "0.1", "--out", str(out),
        stdout=write_end, stderr=subprocess.PIPE,
    )  # fmt: skip
    os.close(write_end)
    _, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 141, stderr
    assert stderr == ""
    with can.LogReader(str(out)) as reader:
        assert sum(1 for _ in reader) == 3 * 100 + 10


def test_record_shows_progress_on_a_terminal_only_and_not_with_quiet(
    tmp_path: Path, stderr_on_a_terminal: Callable[[list[str]], str]
) -> None:
    def _on_a_terminal(*args: str) -> str:
        return stderr_on_a_terminal([sys.executable, "-m", "clutch_gateway.plant", *args])

    args = ("record", "--scenario", "step", "--duration", "2", "--out", str(tmp_path / "x.log"))
    shown = _on_a_terminal(*args)
    assert "record step:" in shown and "%|" in shown
    assert "record step" not in _on_a_terminal(*args, "--quiet")
    piped = subprocess.run(
        [sys.executable, "-m", "clutch_gateway.plant", *args],
        capture_output=True, text=True, check=False, timeout=300,
    )
    assert piped.returncode == 0 and piped.stderr == ""


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0
    assert capsys.readouterr().out.strip() == f"clutch-plant {version('clutch-gateway')}"


@pytest.mark.parametrize("option", [["--debug"], ["--quiet"], ["--log-level", "warning"]])
def test_global_options_after_the_subcommand(capsys: pytest.CaptureFixture[str], option: list[str]) -> None:
    assert main(["scenarios", *option]) == 0
    assert "shift-1-2" in capsys.readouterr().out


def test_a_global_option_before_the_subcommand_is_not_reset_by_it(tmp_path: Path) -> None:
    from clutch_gateway.plant.errors import ScenarioError

    with pytest.raises(ScenarioError):  # --debug: the traceback, not the one-line error
        main(["--debug", "record", "--scenario", "nope", "--out", str(tmp_path / "x.log")])


def test_errors_under_systemd_carry_journald_priority_and_no_time(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    args = ["record", "--scenario", "nope", "--out", str(tmp_path / "x.log"), "--log-level", "DEBUG"]
    monkeypatch.setenv("JOURNAL_STREAM", "8:12345")
    assert main(args) == 1
    assert capsys.readouterr().err.startswith("<3>error: unknown scenario 'nope'")
    monkeypatch.delenv("JOURNAL_STREAM")
    assert main(args) == 1
    stamped = (
        r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3} clutch_gateway\.plant\.cli error: unknown scenario 'nope'"
    )
    assert re.match(stamped, capsys.readouterr().err)


def test_every_subcommand_help_has_a_description_and_an_example(capsys: pytest.CaptureFixture[str]) -> None:
    for command in ("scenarios", "params", "record", "run", "plot-step"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        text = capsys.readouterr().out
        assert f"\nexample:\n  clutch-plant {command}" in text, command
        description = text.split("\n\n")[1]
        assert len(description.splitlines()) == 1 and description.endswith("."), description


def test_plot_step_refuses_an_image_format_matplotlib_does_not_write(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["plot-step", "--out", str(tmp_path / "s.xyz")]) == 1
    line = _error_line(capsys)
    assert "'.xyz'" in line and "png" in line
    assert not (tmp_path / "s.xyz").exists()


def test_an_mf4_log_without_asammdf_names_the_extra(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    if importlib.util.find_spec("asammdf") is not None:
        pytest.skip("asammdf is installed: MF4 can be written")
    assert main(["record", "--scenario", "step", "--duration", "0.01", "--out", str(tmp_path / "t.mf4")]) == 1
    assert "[mf4]" in _error_line(capsys)


def test_run_takes_its_bus_from_python_cans_configuration(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # The bus options are python-can's (can.cli): what the command line does not give,
    # python-can's configuration discovery supplies, as for can.logger.
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "plant-from-env")
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    assert main(["run", "--scenario", "step", "--duration", "0.05"]) == 0
    assert "broadcasting step on Virtual bus channel plant-from-env" in capsys.readouterr().out
    # Its Ctrl-C handler goes with it: left installed, it swallowed the next SIGINT of the
    # process (a later test's, or an embedding tool's).
    assert {s: signal.getsignal(s) for s in handlers} == handlers


def test_run_without_any_interface_names_what_to_set(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setattr("can.util.load_file_config", lambda *a, **k: {})
    assert main(["run", "--channel", "x", "--scenario", "step", "--duration", "0.05"]) == 1
    assert _error_line(capsys).startswith("error: interface: not set (give --interface")


def test_an_unknown_interface_is_a_usage_error() -> None:
    with pytest.raises(SystemExit) as exc:
        main(["run", "--interface", "bogus", "--channel", "x", "--scenario", "step"])
    assert exc.value.code == 2


@pytest.mark.parametrize("bad", ["0", "-1", "1.5", "nan", "inf"])
def test_run_refuses_a_pace_outside_zero_to_one_in_one_line(
    bad: str, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["run", "--interface", "virtual", "--channel", "pace-bad", "--scenario", "step", "--pace", bad]
    assert main(args) == 1
    assert _error_line(capsys).startswith(
        "error: --pace must be a number of simulated seconds per wall second in (0, 1] (1 = real time), got "
    )


def test_run_refuses_a_pace_that_is_not_a_number_as_a_usage_error() -> None:
    with pytest.raises(SystemExit) as exc:
        main(["run", "--interface", "virtual", "--channel", "x", "--scenario", "step", "--pace", "slow"])
    assert exc.value.code == 2


def test_a_paced_run_says_so_and_gives_its_times_as_simulated(capsys: pytest.CaptureFixture[str]) -> None:
    args = ["run", "--interface", "virtual", "--channel", "pace-ok", "--scenario", "step",
            "--duration", "0.05", "--pace", "0.5"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "for 0.05 s; paced at 0.5 simulated s per wall s, 2x slower than real time\n" in out
    m = re.search(r"sent \d+ frames in (\d+) ticks; .* us \(simulated time\); work per tick p50 \d+ us", out)
    assert m and int(m[1]) == 50, out
