"""Slow drift of the actuators' parameters within a run: plate wear and spring relaxation.

A clutch's kiss point is not a constant: as the friction linings wear, the piston must
travel further before the plates touch, so the fill takes more oil; the return spring
relaxes a little as it ages. A real rig shows this over thousands of shifts; the rig
emulator compresses it into a run, so that an estimator which learns the fill (the UKF
does) is seen to follow it (``docs/rig-realism.md``). Each parameter runs from its value
at scenario time 0 towards that plus its total drift ``D`` (``plant/params/powertrain.toml``),
as a pack's wear-in levels off::

    value(t) = value(0) + D (1 - exp(-t / T_drift))

so a long run (the bench service's 600 s) ends at the worn value, not beyond the stroke.

The rig applies the drift as a slow update of each actuator's packed parameters at every
tick, inside its compiled loop (:func:`apply`), so the values depend on the scenario's
tick alone, not on how the ticks are grouped into calls. Each drifted value is held
inside its parameter's physical range. The packed slot of each parameter is found by
packing it once with another value, so this module needs no knowledge of the packed
layout beyond that the parameter is stored as given.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType

import numpy as np
from numba import njit

from clutch_gateway.calib.parameters import ParameterSet
from clutch_gateway.plant import hydraulics
from clutch_gateway.plant.errors import ParameterError

#: Hydraulic parameter -> the powertrain-file parameter that is its total drift (its unit).
DRIFTS: Mapping[str, str] = MappingProxyType(
    {
        "kiss_stroke": "kiss_stroke_drift",
        "return_spring_preload": "return_spring_preload_drift",
    }
)
#: The powertrain-file parameter of the drift's time constant, s.
TIME_CONSTANT = "drift_time_constant"


def _slot(params: ParameterSet, name: str) -> int:
    """Index of parameter ``name`` in ``hydraulics.pack(params)``, where it must be stored as given."""
    par = params.parameter(name)
    value = params.scalar(name)
    other = value * 0.999 if value * 0.999 >= par.minimum else value * 1.001
    base = hydraulics.pack(params)
    moved = hydraulics.pack(params.with_values(**{name: other}))
    changed = np.flatnonzero(base != moved)
    if changed.size != 1 or moved[changed[0]] != other or base[changed[0]] != value:
        raise ParameterError(f"{params.origin}: {name} is not one packed value of its own; it cannot drift")
    return int(changed[0])


class Drift:
    """The drifting parameters of one actuator, from its (perturbed) parameter set.

    Parameters
    ----------
    hydraulic : ParameterSet
        The actuator's parameters at scenario time 0.
    drifts : ParameterSet
        The set holding :data:`DRIFTS` and :data:`TIME_CONSTANT` (the powertrain's).
    """

    def __init__(self, hydraulic: ParameterSet, drifts: ParameterSet) -> None:
        self.start = hydraulic
        self.drifts = {name: drifts.scalar(total) for name, total in DRIFTS.items()}
        self.time_constant = drifts.scalar(TIME_CONSTANT)

    def values(self, time: float) -> dict[str, float]:
        """The drifted parameters at scenario ``time`` (s), each held inside its range."""
        share = -math.expm1(-max(time, 0.0) / self.time_constant)
        out = {}
        for name, total in self.drifts.items():
            par = self.start.parameter(name)
            value = self.start.scalar(name) + total * share
            out[name] = min(max(value, par.minimum), par.maximum)
        return out

    def table(self) -> np.ndarray:
        """Rows ``(slot, value at 0, total drift, min, max)`` of each parameter, for :func:`apply`."""
        rows = []
        for name, total in self.drifts.items():
            par = self.start.parameter(name)
            rows.append((_slot(self.start, name), self.start.scalar(name), total, par.minimum, par.maximum))
        return np.array(rows, dtype=np.float64)


@njit(cache=True, error_model="numpy")
def apply(p: np.ndarray, table: np.ndarray, time_constant: float, time: float) -> None:
    """Write the drifted parameters (:meth:`Drift.table`) at scenario ``time`` (s) into ``p``, in place."""
    share = -math.expm1(-max(time, 0.0) / time_constant)
    for r in range(table.shape[0]):
        value = table[r, 1] + table[r, 2] * share
        p[int(table[r, 0])] = min(max(value, table[r, 3]), table[r, 4])
