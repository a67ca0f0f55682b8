"""Properties of the transmission fluid (ATF) against temperature and pressure.

The rig's hydraulics (:mod:`clutch_gateway.plant.hydraulics`) read these through
``hydraulics.set_operating_point``; the formulas and their sources are in
``docs/rig-realism.md``, "Valve, solenoid and oil".

* Kinematic viscosity: Walther's equation as standardised in ASTM D341,
  ``log10 log10(nu + 0.7) = A - B log10 T`` (nu in mm^2/s, T in K), through the two points
  an oil datasheet gives (40 degC and 100 degC, the ASTM D445 / ISO 3104 reference
  temperatures).
* Density: linear thermal expansion from its value at a reference temperature.
* Bulk modulus of the air-free oil: falls exponentially with temperature.
* Effective bulk modulus of oil with entrained air: Boyle's law for the air, a linear
  liquid, the mixture's ``-V dp/dV`` (the form of Gholizadeh, Burton and Schoenau's survey,
  Int. J. Fluid Power 12(3), 2011): it falls steeply towards tank pressure, where the
  air's share of the volume grows.

All functions are compiled (numba) so that the compiled model can call them; all take
and return SI units unless the name says otherwise.
"""

from __future__ import annotations

import math

from numba import njit

#: Reference temperatures of a viscosity datasheet (ASTM D445 / ISO 3104), K.
DATASHEET_LOW = 313.15
DATASHEET_HIGH = 373.15

#: Atmospheric (absolute) pressure at which the entrained-air fraction is stated, Pa.
ATMOSPHERIC = 101325.0

#: ASTM D341's constant for kinematic viscosities above 2 mm^2/s.
_WALTHER_SHIFT = 0.7


@njit(cache=True, error_model="numpy")
def walther_constants(nu_low: float, nu_high: float) -> tuple[float, float]:
    """Walther's ``A, B`` through the viscosities at 40 degC and 100 degC.

    Parameters
    ----------
    nu_low, nu_high : float
        Kinematic viscosity in m^2/s at :data:`DATASHEET_LOW` and :data:`DATASHEET_HIGH`
        (datasheet values are in mm^2/s = cSt: 1 cSt = 1e-6 m^2/s).

    Returns
    -------
    tuple of float
        ``A`` and ``B`` of ``log10 log10(nu_cSt + 0.7) = A - B log10(T)``.
    """
    z_low = math.log10(math.log10(nu_low * 1e6 + _WALTHER_SHIFT))
    z_high = math.log10(math.log10(nu_high * 1e6 + _WALTHER_SHIFT))
    b = (z_low - z_high) / (math.log10(DATASHEET_HIGH) - math.log10(DATASHEET_LOW))
    return z_low + b * math.log10(DATASHEET_LOW), b


@njit(cache=True, error_model="numpy")
def kinematic_viscosity(temperature: float, a: float, b: float) -> float:
    """Kinematic viscosity in m^2/s at ``temperature`` (K); ``a, b`` from :func:`walther_constants`."""
    return float((10.0 ** (10.0 ** (a - b * math.log10(temperature))) - _WALTHER_SHIFT) * 1e-6)


@njit(cache=True, error_model="numpy")
def density(temperature: float, rho_ref: float, t_ref: float, expansion: float) -> float:
    """Density in kg/m^3 at ``temperature`` (K): ``rho_ref / (1 + expansion (T - t_ref))``.

    ``expansion`` is the volumetric thermal expansion coefficient in 1/K (mineral oils and
    ATFs 6.5-7.5e-4).
    """
    return float(rho_ref / (1.0 + expansion * (temperature - t_ref)))


@njit(cache=True, error_model="numpy")
def oil_bulk_modulus(temperature: float, beta_ref: float, t_ref: float, coefficient: float) -> float:
    """Bulk modulus of the air-free oil in Pa at ``temperature`` (K): ``beta_ref exp(-c (T - t_ref))``."""
    return float(beta_ref * math.exp(-coefficient * (temperature - t_ref)))


@njit(cache=True, error_model="numpy")
def effective_bulk_modulus(pressure: float, beta_oil: float, air_fraction: float) -> float:
    """Effective bulk modulus in Pa of oil carrying entrained air, at gauge ``pressure`` (Pa).

    A volume ``V0`` at atmospheric pressure ``p0`` holds the air fraction ``x0``. At the
    absolute pressure ``P`` the air takes ``x0 V0 p0 / P`` (Boyle, isothermal: a bubble of
    less than a millimetre exchanges its heat with the oil within milliseconds) and the oil
    ``(1 - x0) V0`` (its own compression, below 0.1 %, is left out of the volumes), so::

        beta_e = -V dP/dV = ((1 - x0) + x0 p0/P) / ((1 - x0)/beta_oil + x0 p0/P^2)

    It tends to ``beta_oil`` at high pressure and falls towards ``P / x0`` near tank.
    Below 0.1 atm absolute the air is held at that volume (the cavitation the model does
    not describe), so that the modulus stays positive.
    """
    absolute = max(pressure + ATMOSPHERIC, 0.1 * ATMOSPHERIC)
    air = air_fraction * ATMOSPHERIC / absolute
    return float(((1.0 - air_fraction) + air) / ((1.0 - air_fraction) / beta_oil + air / absolute))
