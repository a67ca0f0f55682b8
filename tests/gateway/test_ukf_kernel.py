"""The compiled UKF kernel's own numerics (gateway/estimators/ukf_kernel.py), against numpy and Python.

The kernel as a whole is held to the filterpy backend in test_ukf_backends.py; these are
the pieces it writes out instead of calling a library: the eigen-solver of the covariance
repair and the exactly rounded sum of the NIS window.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from clutch_gateway.gateway.estimators import ukf_kernel
from clutch_gateway.gateway.estimators.ukf_kernel import _fsum, symmetric_eigen


def _random_symmetric(rng: np.random.Generator, indefinite: bool) -> np.ndarray:
    # Columns over eight decades, as the filter's states in MPa, mm and factors are.
    a = rng.normal(size=(7, 7)) * 10.0 ** rng.uniform(-6.0, 2.0, size=7)
    P = a @ a.T
    if indefinite:
        P -= np.eye(7) * np.linalg.eigvalsh(P)[2]
    return P


@pytest.mark.parametrize("indefinite", [False, True])
def test_the_jacobi_eigen_solver_agrees_with_lapack(indefinite: bool) -> None:
    rng = np.random.default_rng(11)
    for _ in range(300):
        P = _random_symmetric(rng, indefinite)
        w, V = np.empty(7), np.empty((7, 7))
        symmetric_eigen(P.copy(), w, V)
        scale = float(np.max(np.abs(P)))
        np.testing.assert_allclose(w, np.linalg.eigvalsh(P), rtol=0.0, atol=1e-13 * scale)
        assert np.all(np.diff(w) >= 0.0)
        np.testing.assert_allclose(V @ np.diag(w) @ V.T, P, rtol=0.0, atol=1e-13 * scale)
        np.testing.assert_allclose(V.T @ V, np.eye(7), rtol=0.0, atol=1e-13)


def test_the_window_sum_is_math_fsum_to_the_bit() -> None:
    rng = np.random.default_rng(12)
    partials = np.empty(64)
    for _ in range(500):
        n = int(rng.integers(1, 200))
        # NIS samples clipped at 15.1, with magnitudes whose naive sum loses bits.
        values = np.minimum(rng.chisquare(1, n) * 10.0 ** rng.uniform(-12.0, 1.0, n), 15.14)
        assert _fsum(values, partials) == math.fsum(values.tolist())
    cancelling = np.array([1e16, 1.0, -1e16, 1e-16, 3.0])
    assert _fsum(cancelling, partials) == math.fsum(cancelling.tolist()) == 4.0


def test_warm_up_compiles_the_kernel() -> None:
    seconds = ukf_kernel.warm_up()
    assert seconds > 0.0
    assert ukf_kernel.ukf_step.signatures
