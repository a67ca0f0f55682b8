"""Clutch-pressure tracking control on the estimate: trajectories, the controller, its design.

:mod:`~clutch_gateway.gateway.control.trajectory` reads the target clutch-pressure
trajectories (TOML data, ``gateway/trajectories/``); :mod:`~clutch_gateway.gateway.control.controller`
tracks them per clutch by feedforward through the nominal static map of
``gateway/params/actuator.toml`` plus PI feedback on the *estimated* clutch pressure,
and seals ``TCU_SolenoidCommand``. ``docs/control.md`` has the design.
"""
