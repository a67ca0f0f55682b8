"""Fixed-step stiff integrator for the rig's physics.

The hydraulic nodes of the clutch actuator have time constants of 10-300 µs while the
frames go out every 1 ms, and the clutch friction torque is regularised steeply around
zero slip. Explicit methods would need steps far below 10 µs; an adaptive implicit
solver driven from Python (scipy's LSODA) reaches only 1.6-4.5x real time for one
clutch (``docs/models.md`` §8). We therefore use the two-stage
Rosenbrock-W method ROS2 of Verwer, Spee, Blom and Hundsdorfer (SIAM J. Sci. Comput.
20(4), 1999), compiled with numba:

* it is L-stable, so the fast pressure and contact modes are damped instead of ringing;
* it is of order two for *any* matrix W, so a finite-difference (even block-diagonal or
  slightly stale) Jacobian costs accuracy nothing in order, only in error constant;
* it is linearly implicit: two solves with one LU factorisation per step, no Newton loop,
  hence a fixed, predictable cost per step, which is what a real-time emulator needs.

A model writes its step from the stages here, calling its own right-hand side::

    f0 = rhs(x, u, p)
    xs, dx = fd_points(x, SCALE)
    fs = np.empty_like(xs)
    for j in range(x.shape[0]):
        fs[j] = rhs(xs[j], u, p)
    lu, piv, k1 = ros2_first_stage(f0, fs, dx, h)
    x_new = ros2_second_stage(lu, piv, x, k1, rhs(x + h * k1, u, p), h)

rather than passing ``rhs`` to one generic step: numba cannot cache a function that takes
another compiled function as an argument (nor anything that calls it), and a factory of
closures is worse, since closures made by one factory share a cache entry and one model
would silently run the other's compiled code. Written this way, every model's step and
the whole rig load from numba's disk cache in a fresh process.

The rig's own steps use the ``*_into`` forms of the same stages, which write into
scratch arrays made once (:func:`workspace`): a ROS2 step of the 8-state actuator is some 60 flops per
right-hand side, and the two dozen small arrays the allocating form creates per step cost
about as much again. The arithmetic is the same, operation for operation, so both forms
give the same bits (``tests/plant/test_integrator.py`` checks it).

Inputs are held constant over each step (zero-order hold). Callers align steps with the
1 ms command grid so that every input step falls on a step boundary, which is the
breakpoint handling an adaptive solver would otherwise need.

ROS2 carries an embedded first-order solution, the linearly implicit Euler step
``x + h k1`` (Verwer et al. 1999, §2), so the local error estimate
``x_new - (x + h k1) = h/2 (k1 + k2)`` costs no right-hand side (:func:`ros2_error_norm`).
A model may redo a step whose estimate exceeds its tolerance in halves, and those halves
again, down to a fixed depth (``hydraulics._ros2_controlled_into``): every part ends on
the step's own grid, so the inputs stay held over the step and a step the estimate accepts
is the fixed step, bit for bit.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

#: Diagonal coefficient of ROS2: gamma = 1 + 1/sqrt(2) gives L-stability.
GAMMA = 1.0 + 1.0 / np.sqrt(2.0)

#: Relative perturbation for the forward-difference Jacobian (about sqrt(machine eps)).
FD_RELATIVE_STEP = 1.5e-8


@njit(cache=True, error_model="numpy")
def lu_factor(a: np.ndarray, piv: np.ndarray) -> None:
    """Factorise the small dense matrix ``a`` in place (Doolittle, partial pivoting)."""
    lu_factor_n(a, piv, a.shape[0])


@njit(cache=True, error_model="numpy", inline="always")
def lu_factor_n(a: np.ndarray, piv: np.ndarray, n: int) -> None:
    """:func:`lu_factor` of the ``n`` x ``n`` matrix ``a``.

    Given ``n`` as a constant (a model's number of states), numba compiles a version for
    that size whose loops LLVM unrolls: about a third faster for 8 states, same arithmetic.
    """
    for k in range(n):
        p = k
        big = abs(a[k, k])
        for i in range(k + 1, n):
            if abs(a[i, k]) > big:
                big = abs(a[i, k])
                p = i
        piv[k] = p
        if p != k:
            for j in range(n):
                tmp = a[k, j]
                a[k, j] = a[p, j]
                a[p, j] = tmp
        akk = a[k, k]
        if akk == 0.0:
            continue
        for i in range(k + 1, n):
            a[i, k] /= akk
            f = a[i, k]
            if f != 0.0:
                for j in range(k + 1, n):
                    a[i, j] -= f * a[k, j]


@njit(cache=True, error_model="numpy")
def lu_solve(lu: np.ndarray, piv: np.ndarray, b: np.ndarray) -> None:
    """Solve ``A x = b`` in place in ``b`` with the factors from :func:`lu_factor`."""
    lu_solve_n(lu, piv, b, lu.shape[0])


@njit(cache=True, error_model="numpy", inline="always")
def lu_solve_n(lu: np.ndarray, piv: np.ndarray, b: np.ndarray, n: int) -> None:
    """:func:`lu_solve` of size ``n`` (see :func:`lu_factor_n`)."""
    for k in range(n):
        p = piv[k]
        if p != k:
            tmp = b[k]
            b[k] = b[p]
            b[p] = tmp
    for i in range(n):
        s = b[i]
        for j in range(i):
            s -= lu[i, j] * b[j]
        b[i] = s
    for i in range(n - 1, -1, -1):
        s = b[i]
        for j in range(i + 1, n):
            s -= lu[i, j] * b[j]
        b[i] = s / lu[i, i]


@njit(cache=True, error_model="numpy")
def fd_points(x: np.ndarray, scale: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """States perturbed one component at a time, for a forward-difference Jacobian.

    Returns
    -------
    xs : ndarray, shape (n, n)
        Row ``j`` is ``x`` with component ``j`` moved by ``dx[j]``.
    dx : ndarray, shape (n,)
        The perturbations, relative to ``max(|x_j|, scale_j)`` so that pressures in Pa
        and positions in m are perturbed alike.
    """
    n = x.shape[0]
    xs = np.empty((n, n))
    dx = np.empty(n)
    fd_steps_into(x, scale, dx)
    for j in range(n):
        xs[j, :] = x
        xs[j, j] = x[j] + dx[j]
    return xs, dx


@njit(cache=True, error_model="numpy", inline="always")
def fd_steps_into(x: np.ndarray, scale: tuple[float, ...], dx: np.ndarray) -> None:
    """The perturbations of :func:`fd_points`, written into ``dx``."""
    for j in range(x.shape[0]):
        dx[j] = FD_RELATIVE_STEP * max(abs(x[j]), scale[j])


@njit(cache=True, error_model="numpy")
def ros2_first_stage(
    f0: np.ndarray, fs: np.ndarray, dx: np.ndarray, h: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Factor ``W = I - gamma h J`` and solve the first ROS2 stage.

    Parameters
    ----------
    f0 : ndarray, shape (n,)
        ``rhs(x)``.
    fs : ndarray, shape (n, n)
        Row ``j`` is ``rhs(xs[j])`` at the points of :func:`fd_points`.
    dx : ndarray, shape (n,)
        The perturbations of :func:`fd_points`.
    h : float
        Step length in s.

    Returns
    -------
    lu, piv : the factors of W
    k1 : ndarray, shape (n,)
        First stage, ``W k1 = f0``.
    """
    n = f0.shape[0]
    w = np.empty((n, n))
    piv = np.empty(n, dtype=np.int64)
    k1 = np.empty(n)
    ros2_first_stage_into(f0, fs, dx, h, w, piv, k1, n)
    return w, piv, k1


@njit(cache=True, error_model="numpy", inline="always")
def ros2_first_stage_into(
    f0: np.ndarray,
    fs: np.ndarray,
    dx: np.ndarray,
    h: float,
    w: np.ndarray,
    piv: np.ndarray,
    k1: np.ndarray,
    n: int,
) -> None:
    """:func:`ros2_first_stage` of ``n`` states into ``w`` (the LU factors of W), ``piv`` and ``k1``.

    The perturbations ``dx`` must be positive, as :func:`fd_points` makes them for
    positive scales: a difference of exactly zero (a state an entry does not depend on)
    then gives the same signed zero without its division. A constant ``n`` compiles a
    version for that size (:func:`lu_factor_n`).
    """
    c = -GAMMA * h
    for j in range(n):
        for i in range(n):
            d = fs[j, i] - f0[i]
            w[i, j] = c * d / dx[j] if d != 0.0 else c * d
        w[j, j] += 1.0
    lu_factor_n(w, piv, n)
    for i in range(n):
        k1[i] = f0[i]
    lu_solve_n(w, piv, k1, n)


@njit(cache=True, error_model="numpy")
def ros2_second_stage(
    lu: np.ndarray, piv: np.ndarray, x: np.ndarray, k1: np.ndarray, f1: np.ndarray, h: float
) -> np.ndarray:
    """Solve the second ROS2 stage and return the state at the end of the step.

    ``f1`` is ``rhs(x + h k1)``; ``W k2 = f1 - 2 k1``; ``x_new = x + h (3/2 k1 + 1/2 k2)``.
    """
    x_new = np.empty_like(x)
    ros2_second_stage_into(lu, piv, x, k1, f1, h, np.empty_like(x), x_new, x.shape[0])
    return x_new


@njit(cache=True, error_model="numpy", inline="always")
def ros2_second_stage_into(
    lu: np.ndarray,
    piv: np.ndarray,
    x: np.ndarray,
    k1: np.ndarray,
    f1: np.ndarray,
    h: float,
    k2: np.ndarray,
    x_new: np.ndarray,
    n: int,
) -> None:
    """:func:`ros2_second_stage` of ``n`` states into ``x_new`` (which may be ``x``), ``k2`` as scratch."""
    for i in range(n):
        k2[i] = f1[i] - 2.0 * k1[i]
    lu_solve_n(lu, piv, k2, n)
    for i in range(n):
        x_new[i] = x[i] + h * (1.5 * k1[i] + 0.5 * k2[i])


@njit(cache=True, error_model="numpy", inline="always")
def ros2_error_norm(k1: np.ndarray, k2: np.ndarray, h: float, tolerance: tuple[float, ...], n: int) -> float:
    """The ROS2 step's local error estimate ``h/2 (k1 + k2)`` against ``tolerance``, max over ``n`` states.

    ``tolerance[i]`` is the absolute local error state ``i`` may make in one step (its
    unit); ``inf`` leaves a state out. Above 1 the step is too long. NaN (a step that
    broke down) compares as too long with ``not norm <= 1``.
    """
    norm = 0.0
    for i in range(n):
        e = abs(0.5 * h * (k1[i] + k2[i])) / tolerance[i]
        if not e <= norm:
            norm = e
    return norm


@njit(cache=True, error_model="numpy", inline="always")
def ros2_stage_point_into(x: np.ndarray, k1: np.ndarray, h: float, out: np.ndarray, n: int) -> None:
    """The point ``x + h k1`` (``n`` states) where the second stage evaluates the right-hand side."""
    for i in range(n):
        out[i] = x[i] + h * k1[i]


class Workspace(NamedTuple):
    """Scratch arrays of a ROS2 step of an ``n``-state model: views of :func:`workspace`'s arrays.

    ``fs`` row ``j`` is the right-hand side at the ``j``-th perturbed point; ``w`` and
    ``piv`` hold the LU factors of W; ``start`` keeps the state a step started from, for a
    step the error control redoes.
    """

    fs: np.ndarray
    f0: np.ndarray
    f1: np.ndarray
    point: np.ndarray
    dx: np.ndarray
    k1: np.ndarray
    k2: np.ndarray
    w: np.ndarray
    piv: np.ndarray
    start: np.ndarray


def workspace(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Scratch arrays for the ``*_into`` stages of an ``n``-state model: rows of floats, pivots.

    Two plain arrays rather than a :class:`Workspace`: numba checks the type of an array
    argument in well under a microsecond, of a tuple of nine in tens of microseconds,
    which a call per 1 ms tick cannot afford. :func:`scratch` takes the views apart.
    """
    return np.zeros((2 * n + 7, n)), np.zeros(n, dtype=np.int64)


@njit(cache=True, error_model="numpy", inline="always")
def scratch(rows: np.ndarray, piv: np.ndarray) -> Workspace:
    """The :class:`Workspace` views of :func:`workspace`'s arrays."""
    n = rows.shape[1]
    return Workspace(
        rows[:n],
        rows[2 * n],
        rows[2 * n + 1],
        rows[2 * n + 2],
        rows[2 * n + 3],
        rows[2 * n + 4],
        rows[2 * n + 5],
        rows[n : 2 * n],
        piv,
        rows[2 * n + 6],
    )
