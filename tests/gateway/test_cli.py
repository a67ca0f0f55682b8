"""``clutch-gateway``'s conventions: complete outputs, Ctrl-C, closed stdout, options checked first, help."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import signal
import sqlite3
import subprocess
import sys
import time
from collections.abc import Callable
from importlib.metadata import version
from pathlib import Path
from typing import Any

import can
import pytest

import clutch_gateway.gateway.replay
from clutch_gateway.gateway.cli import main
from clutch_gateway.plant.recorder import record_scenario


@pytest.fixture(scope="module")
def rig_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One second of the ``step`` scenario, recorded by the rig emulator (candump)."""
    path = tmp_path_factory.mktemp("cli") / "step.log"
    record_scenario("step", path, duration=1.0)
    return path


def _error_line(capsys: pytest.CaptureFixture[str]) -> str:
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("error: ")
    return err[0]


def _gateway(*args: str, **kwargs: Any) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "clutch_gateway.gateway", *args], text=True, **kwargs)


def test_replay_into_sqlite_keeps_every_frame(
    rig_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "m.db"
    assert main(["replay", str(rig_log), "--estimator", "model", "--out", str(out)]) == 0
    m = re.search(r"(\d+) frames, \d+ ticks, (\d+) gateway frames", capsys.readouterr().out)
    assert m
    frames_in, frames_out = map(int, m.groups())
    assert frames_in == 3100
    conn = sqlite3.connect(out)
    try:
        assert conn.execute("SELECT COUNT(*) FROM messages").fetchone()[0] == frames_in + frames_out
    finally:
        conn.close()


def test_ctrl_c_in_replay_keeps_a_readable_log_and_says_where_it_stopped(tmp_path: Path) -> None:
    log = tmp_path / "long.log"
    record_scenario("step", log, duration=30.0)
    out, report = tmp_path / "m.blf", tmp_path / "r.json"
    proc = _gateway(
        "replay", str(log), "--estimator", "ukf", "--out", str(out), "--report", str(report),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    for _ in range(6000):  # polling, with a generous guard, until frames are in the BLF
        if out.is_file() and out.stat().st_size > 144:
            break
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 130, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    m = re.fullmatch(
        r"warning: interrupted at log time ([\d.]+) s \(([\d.]+) s into (\S+)\); partial output kept in "
        r"(\S+) \((\d+) frames\); no report or plot written",
        lines[0],
    )
    assert m, lines[0]
    assert (m.group(3), m.group(4)) == (str(log), str(out))
    assert 0 < float(m.group(2)) < 30
    with can.LogReader(str(out)) as reader:
        assert sum(1 for _ in reader) == int(m.group(5))
    assert not report.exists()
    assert stdout == ""


def test_a_closed_stdout_ends_quietly_after_the_report_is_written(rig_log: Path, tmp_path: Path) -> None:
    report = tmp_path / "r.json"
    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader is gone before anything is printed (| head -0)
    proc = _gateway(
        "replay", str(rig_log), "--estimator", "model", "--report", str(report),
        stdout=write_end, stderr=subprocess.PIPE,
    )  # fmt: skip
    os.close(write_end)
    _, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 141, stderr
    assert stderr == ""
    assert "A=model,B=model" in json.loads(report.read_text())["runs"]


@pytest.mark.parametrize(
    ("options", "expected"),
    [
        (["--plot", "nodir/p.png"], "--plot {tmp}/nodir/p.png: no such directory"),
        (["--plot", "p.xyz"], "matplotlib writes no '.xyz' images"),
        (["--report", "nodir/r.json"], "--report {tmp}/nodir/r.json: no such directory"),
        (["--report", "."], "is a directory"),
        (["--compare", "ukf,foo"], "--compare: unknown estimator 'foo'"),
        (["--phases", "missing.toml", "--report", "r.json"], "cannot read phases from {tmp}/missing.toml"),
        (["--phases", "missing.toml"], "cannot read phases from {tmp}/missing.toml"),
        (["--phases", "shift.toml"], "the phase breakdown goes into the report; add --report"),
    ],
)
def test_replay_options_are_checked_before_the_replay_runs(
    rig_log: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    options: list[str],
    expected: str,
) -> None:
    (tmp_path / "shift.toml").write_text("[phases]\ntorque = [0.1, 0.2]\n")
    calls: list[Path] = []

    def counted(path: Path, *args: Any, **kwargs: Any) -> clutch_gateway.gateway.replay.ReplayResult:
        calls.append(path)
        return original(path, *args, **kwargs)

    original = clutch_gateway.gateway.replay.replay
    monkeypatch.setattr(clutch_gateway.gateway.replay, "replay", counted)
    args = [o if o.startswith("-") or "," in o else str(tmp_path / o) for o in options]
    assert main(["replay", str(rig_log), "--estimator", "model", *args]) == 1
    assert expected.format(tmp=tmp_path) in _error_line(capsys)
    assert calls == []


def test_an_mf4_output_without_asammdf_names_the_extra(
    rig_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    if importlib.util.find_spec("asammdf") is not None:
        pytest.skip("asammdf is installed: MF4 can be written")
    assert main(["replay", str(rig_log), "--estimator", "model", "--out", str(tmp_path / "m.mf4")]) == 1
    assert "[mf4]" in _error_line(capsys)


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0
    assert capsys.readouterr().out.strip() == f"clutch-gateway {version('clutch-gateway')}"


@pytest.mark.parametrize("option", [["--debug"], ["--quiet"], ["--log-level", "error"]])
def test_global_options_after_the_subcommand(
    rig_log: Path, capsys: pytest.CaptureFixture[str], option: list[str]
) -> None:
    assert main(["check", str(rig_log), *option]) == 0
    assert "failures 0" in capsys.readouterr().out


def test_errors_show_at_any_log_level_and_with_quiet(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = str(tmp_path / "absent.log")
    assert main(["check", missing, "--log-level", "error"]) == 1
    assert capsys.readouterr().err.startswith("error: cannot read")
    assert main(["check", missing, "--quiet"]) == 1
    assert capsys.readouterr().err.startswith("error: cannot read")


def test_estimator_help_lists_the_registry_and_the_clutches_each_serves(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from clutch_gateway.gateway import estimators

    with pytest.raises(SystemExit):
        main(["replay", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for spec in estimators.registered().values():
        assert f"{spec.name} (clutch {'/'.join(sorted(spec.clutches))})" in text, spec.name
    assert "iss (clutch B)" in text and "ukf (clutch A/B)" in text


def test_every_subcommand_help_has_a_description_and_an_example(capsys: pytest.CaptureFixture[str]) -> None:
    for command in ("check", "run", "replay", "demo"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        text = capsys.readouterr().out
        assert f"\nexample:\n  clutch-gateway {command}" in text, command
        description = text.split("\n\n")[1]
        assert len(description.splitlines()) == 1 and description.endswith("."), description


def test_replay_and_compare_show_progress_on_a_terminal(
    rig_log: Path, stderr_on_a_terminal: Callable[[list[str]], str]
) -> None:
    shown = stderr_on_a_terminal(
        [sys.executable, "-m", "clutch_gateway.gateway", "replay", str(rig_log), "--estimator", "model",
         "--compare", "valve"]
    )
    assert f"replay {rig_log.name}:" in shown and "s of log" in shown
    assert "compare valve:" in shown
    assert f"replaying {rig_log} with valve for --compare" in shown


@pytest.mark.parametrize(
    ("extra", "kept"),
    [
        ([], False),
        (["--report", "r.json"], True),
        (["--plot", "p.png"], True),
        (["--compare", "valve"], True),
    ],
)
def test_replay_keeps_the_series_only_for_what_reads_them(
    rig_log: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, extra: list[str], kept: bool
) -> None:
    real = clutch_gateway.gateway.replay.replay
    asked: list[bool] = []

    def spy(*args: Any, **kwargs: Any) -> Any:
        if args[1] is not None:  # the main replay; --compare's write no output
            asked.append(kwargs.get("series", True))
        return real(*args, **kwargs)

    monkeypatch.setattr(clutch_gateway.gateway.replay, "replay", spy)
    monkeypatch.chdir(tmp_path)
    if "--plot" in extra:
        pytest.importorskip("matplotlib")
    assert main(["replay", str(rig_log), "--estimator", "model", "--out", "o.log", *extra]) == 0
    assert asked == [kept]
