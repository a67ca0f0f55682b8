"""The rig's shipped parameter files: every value with a unit, a range and its source."""

from __future__ import annotations

import pytest

from clutch_gateway.calib.parameters import SOURCE_MARKS
from clutch_gateway.plant.parameters import MODELS, default_parameters


@pytest.mark.parametrize("model", MODELS)
def test_shipped_files_validate_and_name_their_sources(model: str) -> None:
    ps = default_parameters(model)
    assert ps.model == model
    assert ps.version.count(".") == 2
    for par in ps.parameters.values():
        assert par.source in SOURCE_MARKS
        assert par.note.strip(), f"{model}.{par.name} has no note on its source"
        assert par.unit.strip(), f"{model}.{par.name} has no unit"


def test_calibrated_values_point_to_the_calibration_notes() -> None:
    for model in MODELS:
        for par in default_parameters(model).parameters.values():
            if par.source == "C":
                assert "calibration" in par.note, f"{model}.{par.name}"
