"""The rig's parameter files: one per model, shipped in ``plant/params/``.

The file format, validation and ``--mismatch`` are :mod:`clutch_gateway.calib.parameters`'; this module
names the rig's models and finds their files.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from clutch_gateway.calib import parameters as calib

#: The rig's models, each with a shipped parameter file.
MODELS = ("hydraulics", "powertrain", "sensors")


def default_parameters(model: str) -> calib.ParameterSet:
    """The shipped parameters of ``model``."""
    return calib.packaged_parameters("clutch_gateway.plant", model, MODELS)


def load_parameter_sets(overrides: Iterable[str | Path] = ()) -> dict[str, calib.ParameterSet]:
    """Every model's shipped parameters, each replaced by the override file naming it.

    :func:`clutch_gateway.calib.parameters.load_parameter_sets` for the rig's models; one model's
    shipped set alone is :func:`default_parameters`.
    """
    return calib.load_parameter_sets("clutch_gateway.plant", MODELS, overrides)
