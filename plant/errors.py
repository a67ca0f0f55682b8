"""Exceptions of the rig emulator.

Every error a user can cause (a bad scenario name, a parameter file that cannot be read
or holds an unphysical value, an output that cannot be written) is a :class:`PlantError`;
the CLI turns it into a one-line ``error: ...`` and a non-zero exit status.
"""

from __future__ import annotations


class PlantError(Exception):
    """Base class of every error raised by the rig emulator."""


class ParameterError(PlantError, ValueError):
    """A parameter file is unreadable, malformed, or holds a value outside its range.

    Example scenarios: the TOML does not parse; a parameter lacks its ``source`` mark;
    ``orifice_2_diameter`` is negative; ``--mismatch 2`` is asked for.
    """


class ScenarioError(PlantError, ValueError):
    """A scenario is unknown or its data are malformed.

    Example scenarios: ``--scenario stpe``; an input table whose times do not increase.
    """


class OutputError(PlantError, OSError):
    """A log or plot cannot be written, or its format is not one python-can writes."""
