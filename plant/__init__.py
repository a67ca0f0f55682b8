"""Rig emulator: full-order clutch actuators and a 2-speed AT powertrain on CAN.

The plant never imports the gateway; the two meet only on the bus, through the DBC
shipped in :mod:`dbc`.
"""

__version__ = "0.1.0"
