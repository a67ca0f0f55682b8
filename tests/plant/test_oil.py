"""The ATF's properties against temperature and pressure (plant/oil.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from clutch_gateway.plant import oil
from clutch_gateway.plant.parameters import default_parameters


@pytest.fixture(scope="module")
def walther() -> tuple[float, float]:
    ps = default_parameters("hydraulics")
    return oil.walther_constants(ps.scalar("kinematic_viscosity_40c"), ps.scalar("kinematic_viscosity_100c"))


def test_viscosity_passes_through_the_datasheet_points(walther: tuple[float, float]) -> None:
    ps = default_parameters("hydraulics")
    assert oil.kinematic_viscosity(313.15, *walther) == pytest.approx(
        ps.scalar("kinematic_viscosity_40c"), rel=1e-12
    )
    assert oil.kinematic_viscosity(373.15, *walther) == pytest.approx(
        ps.scalar("kinematic_viscosity_100c"), rel=1e-12
    )


def test_viscosity_falls_monotonically_and_follows_walthers_straight_line(
    walther: tuple[float, float],
) -> None:
    t = np.linspace(233.15, 423.15, 200)
    nu = np.array([oil.kinematic_viscosity(v, *walther) for v in t])
    assert np.all(np.diff(nu) < 0.0)
    # ASTM D341: log log (nu + 0.7) is a straight line in log T.
    z = np.log10(np.log10(nu * 1e6 + 0.7))
    fit = np.polyfit(np.log10(t), z, 1)
    assert np.abs(np.polyval(fit, np.log10(t)) - z).max() < 1e-12
    # An ATF of this class: some 10x thicker at 0 degC than at 40 degC, far thicker at -40.
    ratio = oil.kinematic_viscosity(273.15, *walther) / oil.kinematic_viscosity(313.15, *walther)
    assert 4.0 < ratio < 15.0


def test_density_falls_with_temperature_from_its_reference_value() -> None:
    assert oil.density(313.15, 860.0, 313.15, 7e-4) == 860.0
    assert oil.density(373.15, 860.0, 313.15, 7e-4) == pytest.approx(860.0 / 1.042)
    assert oil.density(273.15, 860.0, 313.15, 7e-4) > 860.0


def test_oil_bulk_modulus_falls_with_temperature() -> None:
    assert oil.oil_bulk_modulus(313.15, 1.6e9, 313.15, 5e-3) == 1.6e9
    assert oil.oil_bulk_modulus(373.15, 1.6e9, 313.15, 5e-3) == pytest.approx(1.6e9 * math.exp(-0.3))


def test_entrained_air_softens_the_oil_near_tank_pressure_only() -> None:
    beta = 1.6e9
    pressures = np.linspace(0.0, 3e6, 301)
    with_air = np.array([oil.effective_bulk_modulus(p, beta, 0.005) for p in pressures])
    assert np.all(np.diff(with_air) > 0.0)
    assert with_air[0] < 0.05 * beta  # about 20 MPa at tank
    assert with_air[-1] > 0.85 * beta
    assert oil.effective_bulk_modulus(100e6, beta, 0.005) == pytest.approx(beta, rel=1e-3)
    assert oil.effective_bulk_modulus(0.0, beta, 0.0) == beta
    # Isothermal limit near tank: P / x0 for the air alone.
    assert oil.effective_bulk_modulus(0.0, 1e30, 0.005) == pytest.approx(oil.ATMOSPHERIC / 0.005, rel=0.01)
