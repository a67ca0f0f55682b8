"""Configuration: one precedence (option > environment > file > default), errors naming key and origin."""

from __future__ import annotations

from pathlib import Path

import pytest

from clutch_gateway.gateway.config import DEFAULT_PACE, DEFAULT_TIMEOUT_PERIODS, load_config
from clutch_gateway.gateway.core import estimator_context
from clutch_gateway.gateway.errors import ConfigError
from clutch_gateway.gateway.estimators.registry import BUILTIN, EstimatorSpec, Registry, spec_of_class

from .conftest import EchoPS4

#: What a pace out of range is told.
_PACE = "must be a number of simulated seconds per wall second in (0, 1]"


def _toml(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "gateway.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_each_layer_overrides_the_one_below(tmp_path: Path, echo: str) -> None:
    path = _toml(tmp_path, 'estimator = "echo"\nrate_hz = 250\ntimeout_periods = 7\n')
    env = {"CLUTCH_GATEWAY_RATE_HZ": "500", "CLUTCH_GATEWAY_MAX_BAD_COUNTERS": "3"}
    cfg = load_config({"rate_hz": 750.0}, env, path)
    assert (cfg.rate_hz, cfg.max_bad_counters, cfg.timeout_periods) == (750.0, 3, 7)
    assert cfg.origins["rate_hz"] == "option --rate"
    assert cfg.origins["max_bad_counters"] == "environment CLUTCH_GATEWAY_MAX_BAD_COUNTERS"
    assert cfg.origins["timeout_periods"] == f"file {path}"
    assert load_config({"rate_hz": None}, env, path).rate_hz == 500.0
    assert load_config({}, {}, path).rate_hz == 250.0
    defaults = load_config({"estimator": "echo"}, {}, None)
    assert defaults.timeout_periods == DEFAULT_TIMEOUT_PERIODS
    assert defaults.origins["timeout_periods"] == "default"


def test_the_pace_takes_the_same_precedence_and_defaults_to_real_time(tmp_path: Path, echo: str) -> None:
    path = _toml(tmp_path, 'estimator = "echo"\npace = 0.1\n')
    env = {"CLUTCH_GATEWAY_PACE": "0.05"}
    assert load_config({"pace": 0.02}, env, path).pace == 0.02
    assert load_config({"pace": None}, env, path).origins["pace"] == "environment CLUTCH_GATEWAY_PACE"
    assert load_config({}, env, path).pace == 0.05
    assert load_config({}, {}, path).pace == 0.1
    default = load_config({"estimator": "echo"}, {}, None)
    assert default.pace == DEFAULT_PACE == 1.0 and default.origins["pace"] == "default"
    # An integer in the file is a pace too: 1 is real time.
    assert load_config({}, {}, _toml(tmp_path, 'estimator = "echo"\npace = 1\n')).pace == 1.0


def test_estimators_merge_clutch_by_clutch(tmp_path: Path, echo: str) -> None:
    path = _toml(tmp_path, '[estimator]\nA = "echo"\nB = "echo"\n')
    cfg = load_config({"estimator": "B=echo_b"}, {}, path)
    assert dict(cfg.estimators) == {"A": "echo", "B": "echo_b"}
    assert cfg.origins["estimator.A"] == f"file {path}"
    assert cfg.origins["estimator.B"] == "option --estimator"


def test_config_file_from_the_environment(tmp_path: Path, echo: str) -> None:
    path = _toml(tmp_path, 'estimator = "echo"\nskip_bad = true\n')
    assert load_config({}, {"CLUTCH_GATEWAY_CONFIG": str(path)}).skip_bad is True


def test_boolean_from_the_environment(echo: str) -> None:
    env = {"CLUTCH_GATEWAY_SKIP_BAD": "yes", "CLUTCH_GATEWAY_ESTIMATOR": "A=echo,B=echo_b"}
    cfg = load_config({}, env)
    assert cfg.skip_bad is True
    assert dict(cfg.estimators) == {"A": "echo", "B": "echo_b"}


@pytest.mark.parametrize(
    ("options", "env", "file_text", "expected"),
    [
        ({"rate_hz": 0.0}, {}, None, "rate_hz: 0.0 must be a positive number of Hz (from option --rate)"),
        (
            {},
            {"CLUTCH_GATEWAY_TIMEOUT_PERIODS": "five"},
            None,
            "timeout_periods: expected an int, got 'five' (from environment CLUTCH_GATEWAY_TIMEOUT_PERIODS)",
        ),
        (
            {},
            {"CLUTCH_GATEWAY_RATEHZ": "500"},
            None,
            "unknown key 'ratehz' (from environment CLUTCH_GATEWAY_RATEHZ)",
        ),
        ({}, {}, "max_bad_counters = 0\n", "max_bad_counters: 0 must be at least 1 (from file"),
        ({}, {}, "timeout_period = 5\n", "unknown key 'timeout_period' (from file"),
        ({}, {}, 'rate_hz = "fast"\n', "rate_hz: expected a float, got 'fast' (from file"),
        ({}, {}, "skip_bad = 1\n", "skip_bad: expected a bool, got 1 (from file"),
        ({}, {}, "nis_window = 0.0\n", "nis_window: 0.0 must be a positive number of seconds (from file"),
        ({"pace": 0.0}, {}, None, f"pace: 0.0 {_PACE}"),
        ({"pace": 2.0}, {}, None, f"pace: 2.0 {_PACE} (1 = real time) (from option --pace)"),
        ({}, {"CLUTCH_GATEWAY_PACE": "nan"}, None, f"pace: nan {_PACE} (1 = real time) (from environment"),
        ({}, {"CLUTCH_GATEWAY_PACE": "slow"}, None, "pace: expected a float, got 'slow' (from environment"),
        ({}, {}, "pace = -0.1\n", f"pace: -0.1 {_PACE} (1 = real time) (from file"),
        ({}, {}, "pace = inf\n", f"pace: inf {_PACE} (1 = real time) (from file"),
        (
            {},
            {"CLUTCH_GATEWAY_NIS_CONFIDENCE": "1.0"},
            None,
            "nis_confidence: 1.0 must be a probability strictly between 0 and 1 (from environment",
        ),
        (
            {"estimator": "A=kalman9"},
            {},
            None,
            "estimator.A: unknown estimator 'kalman9' (registered: ",
        ),
        ({"estimator": "A=echo_b"}, {}, None, "estimator.A: 'echo_b' cannot serve clutch A (it serves B)"),
        ({"estimator": "C=echo"}, {}, None, "estimator: unknown clutch 'C'"),
        ({"estimator": "echo,B=echo"}, {}, None, "estimator: 'echo' is not CLUTCH=NAME"),
        (
            {"estimator": "echo"},
            {},
            "[options.kalman9]\nq = 1.0\n",
            "options.kalman9: unknown estimator 'kalman9'",
        ),
    ],
)
def test_bad_values_name_key_and_origin(
    tmp_path: Path,
    echo: str,
    options: dict[str, object],
    env: dict[str, str],
    file_text: str | None,
    expected: str,
) -> None:
    path = _toml(tmp_path, 'estimator = "echo"\n' + file_text) if file_text is not None else None
    with pytest.raises(ConfigError) as info:
        load_config({"estimator": "echo"} | options, env, path)
    assert expected in str(info.value)


def test_the_default_estimator_must_be_registered(registry: Registry) -> None:
    assert registry.lookup("ukf") is not None, "the default estimator ships with the gateway"
    assert load_config(registry=registry).estimators == {"A": "ukf", "B": "ukf"}
    with pytest.raises(
        ConfigError, match=r"estimator.A: unknown estimator 'ukf' \(registered: .*\(from default\)"
    ):
        load_config(registry=registry.without("ukf"))
    assert registry.lookup("ukf") is not None


def test_unreadable_and_malformed_files(tmp_path: Path, echo: str) -> None:
    with pytest.raises(ConfigError, match=r"cannot read config file .*absent\.toml"):
        load_config({}, {}, tmp_path / "absent.toml")
    with pytest.raises(ConfigError, match=r"gateway\.toml"):
        load_config({}, {}, _toml(tmp_path, "rate_hz = \n"))


def test_the_innovation_monitor_is_configured_by_file_and_environment(tmp_path: Path) -> None:
    from clutch_gateway.gateway.config import DEFAULT_NIS_CONFIDENCE, DEFAULT_NIS_WINDOW
    from clutch_gateway.gateway.estimators.ukf import UkfEstimator

    defaults = load_config()
    assert (defaults.nis_window, defaults.nis_confidence) == (DEFAULT_NIS_WINDOW, DEFAULT_NIS_CONFIDENCE)
    path = _toml(tmp_path, "nis_window = 0.05\nnis_confidence = 0.999\n")
    cfg = load_config({}, {"CLUTCH_GATEWAY_NIS_WINDOW": "0.2"}, path)
    assert (cfg.nis_window, cfg.nis_confidence) == (0.2, 0.999)
    assert cfg.origins["nis_window"] == "environment CLUTCH_GATEWAY_NIS_WINDOW"
    monitor = UkfEstimator("A", 500.0, estimator_context(cfg, "ukf")).monitor
    # 0.2 s at 500 Hz.
    assert monitor.window == 100 and monitor.clip == pytest.approx(10.83, abs=0.01)


def test_estimator_options_reach_the_config(tmp_path: Path, echo: str) -> None:
    path = _toml(tmp_path, 'estimator = "echo"\n[options.echo]\ngain = 0.5\nmode = "fast"\n')
    assert dict(load_config({}, {}, path).options["echo"]) == {"gain": 0.5, "mode": "fast"}


def test_registry_refuses_duplicates_and_unknown_clutches(registry: Registry) -> None:
    with pytest.raises(ValueError, match="listed twice"):
        registry.with_specs(EstimatorSpec("echo", EchoPS4))
    with pytest.raises(ValueError, match="subset"):
        EstimatorSpec("other", EchoPS4, clutches=frozenset({"C"}))
    with pytest.raises(ValueError, match="lower-case identifier"):
        EstimatorSpec("Other", EchoPS4)
    assert "other" not in registry.names()


@pytest.mark.parametrize(
    ("table", "expected"),
    [
        (
            "[options.smo]\ngain = \"small\"\n",
            "options.smo: unknown key 'gain' (known: carry_offset, gains, readout)",
        ),
        ("[options.smo]\ngains = \"medium\"\n", "options.smo.gains: 'medium' is not one of large, small"),
        ("[options.iss]\ntorque_gain = \"high\"\n", "options.iss.torque_gain: expected a float, got 'high'"),
        ("[options.iss]\ninertia = 1.0\n", "options.iss: unknown key 'inertia'"),
        ("[options.ukf]\nprocess_noize = 1.0\n", "options.ukf: unknown option 'process_noize'"),
        ("[options.ukf]\nalpha = 5.0\n", "options.ukf: "),
        ("[options.model]\nstd = 1.0\n", "options.model: unknown key 'std' (known: none)"),
        ("[options.valve]\nrate = 1.0\n", "options.valve: unknown key 'rate' (known: none)"),
        ("[options.echo_b]\nlevel = 1.0\n", "options.echo_b: unknown key 'level' (known: gain, mode)"),
    ],
)
def test_every_options_table_is_checked_at_start_up_running_or_not(
    tmp_path: Path, registry: Registry, table: str, expected: str
) -> None:
    path = _toml(tmp_path, 'estimator = "echo"\n' + table)
    with pytest.raises(ConfigError) as info:
        load_config({}, {}, path, registry=registry)
    assert expected in str(info.value)
    assert str(info.value).endswith(f"(from file {path})")


def test_a_good_options_table_of_an_idle_estimator_passes(tmp_path: Path, registry: Registry) -> None:
    path = _toml(tmp_path, 'estimator = "echo"\n[options.smo]\ngains = "small"\n[options.ukf]\nalpha = 0.5\n')
    cfg = load_config({}, {}, path, registry=registry)
    assert dict(cfg.options["smo"]) == {"gains": "small"} and dict(cfg.options["ukf"]) == {"alpha": 0.5}


def test_the_builtin_table_agrees_with_the_classes() -> None:
    # The table is read without importing the estimators; their classes say the same.
    for name, spec in BUILTIN.items():
        own = spec_of_class(name, spec.load())  # type: ignore[arg-type]
        assert (own.clutches, own.rate_hz, own.options) == (spec.clutches, spec.rate_hz, spec.options), name
