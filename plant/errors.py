"""Exceptions of the rig emulator.

Every error a user can cause (a bad scenario name, a parameter file that cannot be read
or holds an unphysical value, an output that cannot be written) is a :class:`PlantError`
or a :class:`clutch_gateway.calib.parameters.ParameterError`; the CLI turns it into a one-line
``error: ...`` and a non-zero exit status.
"""

from __future__ import annotations

from clutch_gateway.calib import parameters as calib_parameters


class PlantError(Exception):
    """Base class of every error raised by the rig emulator."""


class ParameterError(PlantError, calib_parameters.ParameterError):
    """A parameter set is unusable by a model of the rig (file-level errors are
    :class:`clutch_gateway.calib.parameters.ParameterError`, of which this is a kind).

    Example scenarios: a table's breakpoints do not increase; the kiss stroke exceeds
    the piston stroke.
    """


class ScenarioError(PlantError, ValueError):
    """A scenario is unknown or its data are malformed.

    Example scenarios: ``--scenario stpe``; an input table whose times do not increase.
    """


class OutputError(PlantError, OSError):
    """A log or plot cannot be written, or its format is not one python-can writes."""


class SimulationError(PlantError, ArithmeticError):
    """The rig's model left the physically possible: a failure of its numerical integration.

    The case it was made for: in hot, thin oil with a valve 10 % off its nominal parameters,
    the spool of clutch B crossed its overlap at 0.35 m/s and the fixed-step integration of
    the feedback chamber broke away, which the error-controlled step now integrates
    (docs/rig-realism.md, integration soundness). No frame of the tick it happened in, or
    after, is sent or written.
    """
