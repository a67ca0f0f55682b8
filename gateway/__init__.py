"""Clutch-pressure gateway: the TCU role on the rig's CAN bus.

The gateway never imports the plant; it knows the rig only through the DBC shipped in
:mod:`dbc`.
"""

__version__ = "0.1.0"
