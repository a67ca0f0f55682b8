"""The rig's parameter files: one per model, shipped in ``plant/params/``.

The file format, validation and ``--mismatch`` are :mod:`calib.parameters`'; this module
names the rig's models and finds their files.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from calib.parameters import ParameterSet, load_parameter_sets, packaged_parameters

#: The rig's models, each with a shipped parameter file.
MODELS = ("hydraulics", "powertrain", "sensors")


def default_parameters(model: str) -> ParameterSet:
    """The shipped parameters of ``model``."""
    return packaged_parameters("plant", model, MODELS)


def load_parameters(overrides: Iterable[str | Path] = ()) -> dict[str, ParameterSet]:
    """Every model's shipped parameters, each replaced by the override file naming it."""
    return load_parameter_sets("plant", MODELS, overrides)
