"""Which bus `run` opens: the gateway's own configuration, else python-can's discovery
(CAN_INTERFACE / CAN_CHANNEL / CAN_BITRATE / CAN_CONFIG, ~/.canrc), never a mix of the two."""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from pathlib import Path

import can
import cantools
import pytest

from clutch_gateway.gateway.cli import main
from clutch_gateway.gateway.config import GatewayConfig
from clutch_gateway.gateway.errors import ConfigError
from clutch_gateway.gateway.live import bus_config, open_bus

CAN_VARIABLES = ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG")


@pytest.fixture
def python_can_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A home without python-can files and an environment without its variables."""
    monkeypatch.setenv("HOME", str(tmp_path))
    for var in CAN_VARIABLES:
        monkeypatch.delenv(var, raising=False)
    if Path("/etc/can.conf").exists():
        pytest.skip("/etc/can.conf on this machine configures python-can for every test")
    yield tmp_path


def test_python_can_environment_supplies_interface_and_channel(
    python_can_home: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    monkeypatch.setenv("CAN_BITRATE", "500000")
    assert bus_config(GatewayConfig()) == {"interface": "virtual", "channel": "from-env", "bitrate": 500000}
    # The gateway's own channel (the unit's instance) wins over python-can's.
    assert bus_config(GatewayConfig(channel="can1"))["channel"] == "can1"


def test_canrc_supplies_the_interface_and_its_own_options(python_can_home: Path) -> None:
    (python_can_home / ".canrc").write_text(
        "[default]\ninterface = virtual\nchannel = from-canrc\nreceive_own_messages = True\n"
    )
    assert bus_config(GatewayConfig()) == {
        "interface": "virtual", "channel": "from-canrc", "receive_own_messages": True,
    }


def test_an_interface_of_the_gateway_ignores_python_cans_configuration(
    python_can_home: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "pcan")
    monkeypatch.setenv("CAN_BITRATE", "500000")
    explicit = GatewayConfig(interface="virtual", channel="x")
    assert bus_config(explicit) == {"interface": "virtual", "channel": "x"}


def test_an_unknown_python_can_interface_is_a_config_error(
    python_can_home: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "nonesuch")
    with pytest.raises(ConfigError, match=r"interface: python-can's configuration: Unknown interface type"):
        bus_config(GatewayConfig(channel="x"))


def test_nothing_anywhere_names_every_place_to_set_it(python_can_home: Path) -> None:
    with pytest.raises(ConfigError, match=r"^interface: not set \(give --interface, .* CAN_INTERFACE"):
        bus_config(GatewayConfig(channel="x"))
    (python_can_home / ".canrc").write_text("[default]\ninterface = virtual\n")
    with pytest.raises(ConfigError, match=r"^channel: not set"):
        bus_config(GatewayConfig())


def test_open_bus_opens_what_python_can_discovered(
    python_can_home: Path, monkeypatch: pytest.MonkeyPatch, db: cantools.database.can.Database
) -> None:
    channel = f"discovered-{uuid.uuid4().hex}"
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", channel)
    bus = open_bus(GatewayConfig(), db)
    peer = can.Bus(interface="virtual", channel=channel)
    try:
        peer.send(can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(8)))
        got = bus.recv(timeout=10)
        assert got is not None and got.arbitration_id == 0x100
    finally:
        peer.shutdown()
        bus.shutdown()


def test_cli_run_without_interface_error_line(python_can_home: Path, echo: str,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--channel", "can0", "--estimator", "echo"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: interface: not set") and err.count("\n") == 1


def test_python_cans_other_bus_options_reach_the_bus_over_its_configuration(
    python_can_home: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from clutch_gateway.gateway.cli import _bus_extras, build_parser

    args = build_parser().parse_args(
        ["run", "-i", "virtual", "-c", "x", "--fd", "--bus-kwargs", "receive_own_messages=True"]
    )
    extra = _bus_extras(args)
    assert extra == {"fd": True, "receive_own_messages": True}
    assert bus_config(GatewayConfig(interface="virtual", channel="x"), extra) == {
        "interface": "virtual",
        "channel": "x",
        "fd": True,
        "receive_own_messages": True,
    }
    # Over python-can's discovery too: the command line's option wins over its file's.
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    found = bus_config(GatewayConfig(), {"receive_own_messages": True})
    assert (found["channel"], found["receive_own_messages"]) == ("from-env", True)


def test_an_interface_python_can_does_not_have_is_a_usage_error(python_can_home: Path) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["run", "--interface", "sockectan", "--channel", "vcan0", "--estimator", "echo"])
    assert exc.value.code == 2
