"""Parameter files: validation with clear errors, provenance, reproducible mismatch."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from clutch_gateway.calib.parameters import (
    ParameterError,
    load_parameter_file,
    load_parameter_sets,
    parse_parameters,
)

KNOWN = ("sensors", "other")

GOOD = """
[meta]
model = "sensors"
version = "9.9.9"
title = "test"

[parameters.gain]
value = 2.0
unit = "1"
min = 0.0
max = 10.0
source = "T"
note = "typical"

[parameters.table]
value = [1.0, 2.0, 3.0]
unit = "Pa"
min = 0.0
max = 10.0
source = "C"
note = "calibrated"

[parameters.step]
value = 1e-4
unit = "s"
min = 1e-6
max = 1e-3
source = "T"
note = "numerical"
mismatch = false
"""


def test_range_violation_names_file_and_parameter() -> None:
    text = GOOD.replace("value = 2.0", "value = 20.0")
    with pytest.raises(ParameterError, match=r"x\.toml: parameter 'gain' = 20 1 is outside"):
        parse_parameters(text, "x.toml", KNOWN)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (('source = "T"\nnote = "typical"', 'source = "Q"\nnote = "typical"'), "source 'Q' is not one of"),
        (('note = "typical"', ""), "lacks note"),
        (('model = "sensors"', 'model = "gearbox"'), "model 'gearbox' is not one of sensors, other"),
        (("value = 2.0", 'value = "two"'), "'value' must be a number"),
        (("value = 2.0", "value = 2.0\nunits = 'x'"), "unknown key"),
        (("[meta]", "[meta\n"), "not valid TOML"),
    ],
)
def test_malformed_files_are_rejected(edit: tuple[str, str], message: str) -> None:
    with pytest.raises(ParameterError, match=message):
        parse_parameters(GOOD.replace(*edit, 1), "x.toml", KNOWN)


def test_unreadable_file_is_a_parameter_error(tmp_path: Path) -> None:
    with pytest.raises(ParameterError, match="cannot read parameter file"):
        load_parameter_file(tmp_path / "absent.toml", KNOWN)


def test_override_replaces_the_model_it_names(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text(GOOD)
    models = ("hydraulics", "powertrain", "sensors")
    sets = load_parameter_sets("clutch_gateway.plant", models, [path])
    assert sets["sensors"].version == "9.9.9"
    assert sets["hydraulics"].origin == "plant/params/hydraulics.toml"
    with pytest.raises(ParameterError, match="a second parameter file"):
        load_parameter_sets("clutch_gateway.plant", models, [path, path])


def test_mismatch_is_reproducible_bounded_and_spares_numerics() -> None:
    ps = parse_parameters(GOOD, "x.toml", KNOWN)
    a = ps.perturbed(0.1, np.random.default_rng(7))
    b = ps.perturbed(0.1, np.random.default_rng(7))
    c = ps.perturbed(0.1, np.random.default_rng(8))
    assert a.scalar("gain") == b.scalar("gain") != c.scalar("gain")
    assert 1.8 <= a.scalar("gain") <= 2.2
    ratio = a.table("table") / ps.table("table")
    assert np.allclose(ratio, ratio[0]) and 0.9 <= ratio[0] <= 1.1
    assert a.scalar("step") == ps.scalar("step")


@pytest.mark.parametrize("fraction", [-0.1, 0.51, float("nan")])
def test_mismatch_out_of_range_is_refused(fraction: float) -> None:
    ps = parse_parameters(GOOD, "x.toml", KNOWN)
    with pytest.raises(ParameterError, match="mismatch fraction"):
        ps.perturbed(fraction, np.random.default_rng(0))


def test_scalar_and_table_accessors_check_kind() -> None:
    ps = parse_parameters(GOOD, "x.toml", KNOWN)
    with pytest.raises(ParameterError, match="must be a scalar"):
        ps.scalar("table")
    with pytest.raises(ParameterError, match="must be a table"):
        ps.table("gain")
    with pytest.raises(ParameterError, match="missing parameter 'nope'"):
        ps.scalar("nope")
