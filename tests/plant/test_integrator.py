"""ROS2 stages: second-order convergence and L-stability on a stiff linear system."""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.linalg import expm

from clutch_gateway.plant.integrator import (
    fd_points,
    lu_factor,
    lu_solve,
    ros2_first_stage,
    ros2_second_stage,
)

A = np.array([[-1.0e4, 10.0, 0.0], [0.0, -1.0, 5.0], [0.0, -5.0, -0.5]])
SCALE = (1.0, 1.0, 1.0)


@njit
def _rhs(x: np.ndarray, a: np.ndarray) -> np.ndarray:
    return a @ x


@njit
def _step(x: np.ndarray, a: np.ndarray, h: float) -> np.ndarray:
    f0 = _rhs(x, a)
    xs, dx = fd_points(x, SCALE)
    fs = np.empty_like(xs)
    for j in range(x.shape[0]):
        fs[j] = _rhs(xs[j], a)
    lu, piv, k1 = ros2_first_stage(f0, fs, dx, h)
    return ros2_second_stage(lu, piv, x, k1, _rhs(x + h * k1, a), h)


def _solve(h: float, t_end: float = 1.0) -> np.ndarray:
    x = np.array([1.0, 1.0, 0.0])
    for _ in range(round(t_end / h)):
        x = _step(x, A, h)
    return x


def test_second_order_convergence_on_a_stiff_system() -> None:
    exact = expm(A) @ np.array([1.0, 1.0, 0.0])
    errors = [np.abs(_solve(h) - exact).max() for h in (1e-3, 5e-4, 2.5e-4)]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(orders > 1.8), orders


def test_stiff_mode_is_damped_not_rung_at_a_large_step() -> None:
    # h |lambda| = 100 on the fast mode: an explicit method explodes, ROS2 (L-stable) damps it.
    x = np.array([1.0, 0.0, 0.0])
    for _ in range(5):
        x = _step(x, A, 1e-2)
    assert abs(x[0]) < 1e-3


def test_lu_solves_with_pivoting() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(size=(6, 6))
    a[0, 0] = 0.0  # forces a row exchange
    b = rng.normal(size=6)
    lu, piv, x = a.copy(), np.empty(6, dtype=np.int64), b.copy()
    lu_factor(lu, piv)
    lu_solve(lu, piv, x)
    assert np.allclose(a @ x, b)
