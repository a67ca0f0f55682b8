"""The units at the interface: SI inside the rig and the gateway, the DBC's units on the bus.

The contract carries pressures in MPa and speeds in rpm (``clutch_rig.dbc``); both sides
compute in Pa and rad/s. One definition of each factor, here, for both.
"""

from __future__ import annotations

import math

#: Pa in one MPa (the DBC's pressure unit).
PA_PER_MPA = 1.0e6
#: rad/s in one rpm (the DBC's speed unit).
RAD_S_PER_RPM = 2.0 * math.pi / 60.0
