"""The systemd units, the vcan0 netdev and the example configuration in deploy/.

`systemd-analyze verify` must pass without a word, and `systemd-analyze security
--offline=yes` must rate each unit's exposure 2.0 or lower (printed). Without
systemd-analyze those two are skipped, except in CI (CI=true), where that is a failure:
.ci/run installs systemd for them.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from clutch_gateway.gateway.cli import build_parser as gateway_parser
from clutch_gateway.gateway.config import load_config
from clutch_gateway.plant.cli import build_parser as plant_parser

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
UNITS = ("clutch-gateway@.service", "clutch-plant@.service")
INSTALL_BIN = "/opt/clutch-gateway/bin/"
MAX_EXPOSURE = 2.0
#: What the unit's specifiers expand to for a system unit, instance can0.
SPECIFIERS = {"%i": "can0", "%E": "/etc", "%C": "/var/cache"}

Unit = dict[str, dict[str, list[str]]]


def read_unit(path: Path) -> Unit:
    """Sections -> key -> every value given (systemd's keys repeat), comments dropped."""
    unit: Unit = {}
    section: dict[str, list[str]] = {}
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("["):
            section = unit.setdefault(line.strip("[]"), {})
            continue
        key, sep, value = line.partition("=")
        assert sep, f"{path.name}: not KEY=VALUE: {raw!r}"
        section.setdefault(key, []).append(value)
    return unit


def expand(command: str, environment: dict[str, str]) -> list[str]:
    for spec, value in SPECIFIERS.items():
        command = command.replace(spec, value)
    words = []
    for word in shlex.split(command):
        # systemd splits an unbraced $VAR on whitespace into words.
        if word.startswith("$") and word[1:] in environment:
            words.extend(environment[word[1:]].split())
        else:
            words.append(word)
    return words


def environment(unit: Unit) -> dict[str, str]:
    out = {}
    for value in unit["Service"].get("Environment", []):
        for item in shlex.split(value):
            key, _, val = item.partition("=")
            out[key] = val
    return out


def test_gateway_exec_start_parses_with_the_current_cli() -> None:
    unit = read_unit(DEPLOY / "clutch-gateway@.service")
    (command,) = unit["Service"]["ExecStart"]
    words = expand(command, environment(unit))
    assert words[0] == INSTALL_BIN + "clutch-gateway"
    args = gateway_parser().parse_args(words[1:])
    assert args.command == "run" and args.channel == "can0"
    assert args.config == Path("/etc/clutch-gateway/gateway.toml")


def test_the_metrics_drop_in_of_the_comment_parses_too() -> None:
    text = (DEPLOY / "clutch-gateway@.service").read_text()
    (command,) = re.findall(r"^#\s+ExecStart=(\S.*--metrics.*)$", text, flags=re.M)
    args = gateway_parser().parse_args(expand(command, {})[1:])
    assert args.metrics == ("127.0.0.1", 9108) and args.channel == "can0"
    assert re.search(r"^#\s+RestrictAddressFamilies=AF_CAN AF_UNIX AF_NETLINK AF_INET AF_INET6$", text, re.M)


def test_plant_exec_start_parses_with_the_current_cli() -> None:
    unit = read_unit(DEPLOY / "clutch-plant@.service")
    (command,) = unit["Service"]["ExecStart"]
    words = expand(command, environment(unit))
    assert words[0] == INSTALL_BIN + "clutch-plant"
    args = plant_parser().parse_args(words[1:])
    assert (args.command, args.interface, args.channel, args.scenario) == ("run", "socketcan", "can0", "sine")


@pytest.mark.parametrize("name", UNITS)
def test_units_are_hardened_as_documented(name: str) -> None:
    service = read_unit(DEPLOY / name)["Service"]
    flag = {k: v[-1] for k, v in service.items()}
    for key in ("DynamicUser", "NoNewPrivileges", "ProtectHome", "PrivateTmp", "PrivateDevices",
                "ProtectKernelTunables", "ProtectKernelModules", "ProtectKernelLogs", "ProtectControlGroups",
                "RestrictNamespaces", "LockPersonality", "RestrictRealtime", "RestrictSUIDSGID"):
        assert flag[key] == "yes", key
    assert flag["ProtectSystem"] == "strict"
    assert flag["CapabilityBoundingSet"] == ""
    assert flag["RestrictAddressFamilies"] == "AF_CAN AF_UNIX AF_NETLINK"
    assert service["SystemCallFilter"][0] == "@system-service"
    assert flag["SystemCallArchitectures"] == "native"
    # numba's JIT needs writable-executable memory; its cache needs a writable directory.
    assert "MemoryDenyWriteExecute" not in service
    cache = flag["CacheDirectory"]
    assert f"NUMBA_CACHE_DIR=%C/{cache}" in service["Environment"]


def test_gateway_unit_is_a_watched_notify_service() -> None:
    unit = read_unit(DEPLOY / "clutch-gateway@.service")
    flag = {k: v[-1] for k, v in unit["Service"].items()}
    assert (flag["Type"], flag["NotifyAccess"], flag["Restart"]) == ("notify", "main", "on-failure")
    assert flag["WatchdogSec"] == "5s"
    assert flag["ConfigurationDirectory"] == "clutch-gateway"


def test_numba_takes_its_cache_directory_from_the_environment(tmp_path: Path) -> None:
    # What CacheDirectory= and NUMBA_CACHE_DIR rely on: compiled code goes there even
    # though the installed package beside it may be read-only.
    code = ("import numpy as np; from clutch_gateway.gateway.estimators.actuator_model import pilot_target; "
            "pilot_target(0.5, np.zeros(64))")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    subprocess.run([sys.executable, "-c", code], env=env, check=True, timeout=300, capture_output=True)
    assert any(p.name.startswith("actuator_model.pilot_target") for p in tmp_path.rglob("*.nbi"))


def test_example_configuration_loads() -> None:
    cfg = load_config(config_file=DEPLOY / "gateway.toml")
    assert cfg.interface == "socketcan" and cfg.channel is None  # the channel is the unit's instance
    assert dict(cfg.estimators) == {"A": "ukf", "B": "iss"}
    assert cfg.origins["estimator.B"] == f"file {DEPLOY / 'gateway.toml'}"


def test_vcan0_netdev_and_network() -> None:
    netdev = read_unit(DEPLOY / "80-vcan0.netdev")
    assert netdev["NetDev"] == {"Name": ["vcan0"], "Kind": ["vcan"], "MTUBytes": ["72"]}
    network = read_unit(DEPLOY / "80-vcan0.network")
    assert network["Match"]["Name"] == ["vcan0"]


def _systemd_analyze() -> str:
    found = shutil.which("systemd-analyze")
    if found is None:
        if os.environ.get("CI") == "true":
            pytest.fail("systemd-analyze is missing in CI (.ci/run installs systemd)", pytrace=False)
        pytest.skip("systemd-analyze is not installed (apt-get install systemd)")
    return found


@pytest.fixture
def installed_units(tmp_path: Path) -> Path:
    """The units with ExecStart pointing at this environment's commands (verify wants them to exist)."""
    bindir = Path(sys.executable).parent
    for name in UNITS:
        text = (DEPLOY / name).read_text().replace(INSTALL_BIN, f"{bindir}/")
        (tmp_path / name).write_text(text)
    return tmp_path


def test_systemd_analyze_verify_finds_nothing(installed_units: Path) -> None:
    analyze = _systemd_analyze()
    done = subprocess.run([analyze, "verify", "--man=no", "clutch-gateway@can0.service",
                           "clutch-plant@vcan0.service"],
                          cwd=installed_units, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0 and done.stdout == done.stderr == "", done.stdout + done.stderr


@pytest.mark.parametrize("name", UNITS)
def test_systemd_analyze_security_exposure(name: str, installed_units: Path) -> None:
    analyze = _systemd_analyze()
    done = subprocess.run([analyze, "security", "--offline=yes", "--no-pager", str(installed_units / name)],
                          cwd=installed_units, capture_output=True, text=True, timeout=120, check=False)
    m = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", done.stdout)
    assert m, done.stdout + done.stderr
    exposure = float(m[1])
    print(f"systemd-analyze security --offline=yes {name}: exposure {exposure}")
    assert exposure <= MAX_EXPOSURE
