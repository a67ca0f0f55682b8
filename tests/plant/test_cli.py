"""``clutch-plant``: listing, recording, and one-line errors with a non-zero exit."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import can
import pytest

from plant.cli import main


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
    from plant.parameters import default_parameters

    shipped = default_parameters("sensors")
    text = (Path(sys.modules["plant"].__file__).parent / "params" / "sensors.toml").read_text()  # type: ignore[arg-type]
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
        [sys.executable, "-m", "plant", "scenarios"], capture_output=True, text=True, check=False, timeout=120
    )
    assert run.returncode == 0, run.stderr
    assert "shift-1-2" in run.stdout


def test_run_on_a_virtual_bus_exits_cleanly() -> None:
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "plant",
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
