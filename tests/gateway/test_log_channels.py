"""Logs of several channels: ``--channel`` picks one, rig frames on two without it are an error."""

from __future__ import annotations

import re
from pathlib import Path

import can
import cantools
import pytest

from clutch_gateway.gateway.cli import main
from clutch_gateway.gateway.config import GatewayConfig
from clutch_gateway.gateway.errors import LogError
from clutch_gateway.gateway.logcheck import check_log
from clutch_gateway.gateway.logs import channel_name
from clutch_gateway.gateway.replay import ReplayResult, replay

from .conftest import RigFrames

TICKS = 40


def _two_buses(db: cantools.database.can.Database, path: Path, channels: tuple[object, object]) -> int:
    """The rig's traffic on two channels, each its own counters (a rig on each bus); frames per channel."""
    per_channel = {c: RigFrames(db) for c in channels}
    frames = []
    for k in range(TICKS):
        for i, (channel, rig) in enumerate(per_channel.items()):
            for m in rig.tick(k, 1.0 + k * 1e-3 + i * 20e-6):
                m.channel = channel
                frames.append(m)
    frames.sort(key=lambda m: m.timestamp)
    with can.Logger(str(path)) as writer:
        for m in frames:
            writer.on_message_received(m)
    return len(frames) // 2


def _replay(path: Path, db: cantools.database.can.Database, channel: str | None = None) -> ReplayResult:
    config = GatewayConfig(estimators={"A": "echo", "B": "echo"})
    if channel is None:
        return replay(path, None, config, db=db)
    return replay(path, None, config, db=db, channel=channel)


@pytest.mark.parametrize(
    ("suffix", "channels", "names"),
    [
        (".asc", (0, 1), ("1", "2")),
        (".blf", (0, 1), ("1", "2")),
        (".log", ("can0", "can1"), ("can0", "can1")),
    ],
)
def test_rig_frames_on_two_channels_are_an_error_naming_them(
    tmp_path: Path, db: cantools.database.can.Database, echo: str, suffix: str,
    channels: tuple[object, object], names: tuple[str, str],
) -> None:
    # Both buses' frames went to one receiver: 2000 counter errors and no word of channels.
    src = tmp_path / f"in{suffix}"
    _two_buses(db, src, channels)
    named = re.escape(f"{src}: rig frames (ID 0x100 first) on 2 channels: {names[0]}, {names[1]}; "
                      "choose one with --channel")
    with pytest.raises(LogError, match=named):
        _replay(src, db)
    with pytest.raises(LogError, match=named):
        replay(src, None, GatewayConfig(estimators={"A": "echo", "B": "echo"}, skip_bad=True), db=db)
    with pytest.raises(LogError, match=named):
        check_log(db, src)


@pytest.mark.parametrize(
    ("suffix", "channels", "pick"), [(".asc", (0, 1), "2"), (".log", ("can0", "can1"), "can1")]
)
def test_channel_picks_one_bus_and_counts_the_others(
    tmp_path: Path, db: cantools.database.can.Database, echo: str, suffix: str,
    channels: tuple[object, object], pick: str,
) -> None:
    src = tmp_path / f"in{suffix}"
    each = _two_buses(db, src, channels)
    result = _replay(src, db, channel=pick)
    assert (result.frames_in, result.other_channels, result.channel) == (each, each, pick)
    assert (result.counts.inputs.counter_errors, result.counts.inputs.crc_errors) == (0, 0)
    checked = check_log(db, src, channel=pick)
    assert (checked.other_channels, checked.failures) == (each, 0)
    assert checked.messages["RIG_Solenoid"].frames == TICKS


def test_a_channel_the_log_does_not_have_is_an_error_naming_those_it_has(
    tmp_path: Path, db: cantools.database.can.Database, echo: str
) -> None:
    src = tmp_path / "in.asc"
    _two_buses(db, src, (0, 1))
    with pytest.raises(LogError, match=r"in\.asc holds no frames on channel 3 \(its channels: 1, 2\)"):
        _replay(src, db, channel="3")


def test_channel_is_refused_for_a_format_without_channels(
    tmp_path: Path, db: cantools.database.can.Database, rig: RigFrames, echo: str
) -> None:
    src = tmp_path / "in.csv"
    with can.Logger(str(src)) as writer:
        for m in rig.tick(0, 1.0):
            writer.on_message_received(m)
    with pytest.raises(LogError, match=r"--channel 1: .*in\.csv is a \.csv log, which records no channels"):
        _replay(src, db, channel="1")


def test_channel_names_are_the_logs_own() -> None:
    # python-can reads an ASC's or BLF's channel 1 as 0 and a TRC's as 1.
    assert [channel_name(0, ".asc"), channel_name(0, ".blf"), channel_name(1, ".trc")] == ["1", "1", "1"]
    assert channel_name("can0", ".log") == "can0"
    assert channel_name(None, ".log") is channel_name(0, ".csv") is None


def test_cli_channel_for_check_and_replay(
    tmp_path: Path, db: cantools.database.can.Database, echo: str, capsys: pytest.CaptureFixture[str]
) -> None:
    src = tmp_path / "in.asc"
    each = _two_buses(db, src, (0, 1))
    assert main(["replay", str(src), "--estimator", "echo"]) == 1
    assert "on 2 channels: 1, 2; choose one with --channel" in capsys.readouterr().err
    assert main(["replay", str(src), "--estimator", "echo", "--channel", "1"]) == 0
    assert f"channel 1; frames on other channels {each} (ignored)" in capsys.readouterr().out
    assert main(["check", str(src)]) == 1
    assert "choose one with --channel" in capsys.readouterr().err
    assert main(["check", str(src), "--channel", "2"]) == 0
    assert f"channel 2, frames on other channels {each} (ignored)" in capsys.readouterr().out
