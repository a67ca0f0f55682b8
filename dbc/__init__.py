"""The signal contract between the rig (``plant``) and the TCU role (``gateway``).

``clutch_rig.dbc`` is the one file both sides read; this package ships it inside the
installed distribution and holds the helpers that interpret what it declares: the
AUTOSAR E2E protection of every frame (:mod:`clutch_gateway.dbc.e2e`), the sending side of a message
(:mod:`clutch_gateway.dbc.transmitter`: counter, range clamp, seal), the units on the bus
(:mod:`clutch_gateway.dbc.units`) and the bus load of the default schedule
(:mod:`clutch_gateway.dbc.busload`). Being
the one package both sides import, it also holds their deadline scheduler
(:mod:`clutch_gateway.dbc.ticker`) and the conventions their command lines share
(:mod:`clutch_gateway.dbc.cli`: logging, global options, interruption, progress bars).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

# cantools takes a few tenths of a second to import: the command lines import this
# package to parse their arguments, and only the commands that read the DBC pay for it.
if TYPE_CHECKING:
    import cantools

#: File name of the contract inside this package.
DBC_NAME = "clutch_rig.dbc"


def dbc_path() -> Path:
    """Return the file-system path of the shipped ``clutch_rig.dbc``."""
    return Path(str(resources.files("clutch_gateway.dbc") / DBC_NAME))


def load_database(*, strict: bool = True) -> cantools.database.can.Database:
    """Load the contract with cantools.

    Parameters
    ----------
    strict : bool
        cantools' strict loading (overlapping or out-of-frame signals are an error).
        Leniency exists only for tools that inspect foreign DBCs; the product keeps it on.
    """
    import cantools

    db = cantools.database.load_file(str(dbc_path()), strict=strict)
    assert isinstance(db, cantools.database.can.Database)
    return db
