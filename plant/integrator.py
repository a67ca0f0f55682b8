"""Fixed-step stiff integrator for the rig's physics.

The hydraulic nodes of the clutch actuator have time constants of 10-300 µs while the
frames go out every 1 ms, and the clutch friction torque is regularised steeply around
zero slip. Explicit methods would need steps far below 10 µs; an adaptive implicit
solver driven from Python (scipy's LSODA) reaches only 1.6-4.5x real time for one
clutch (``../shared/reference/science.md`` §8). We therefore use the two-stage
Rosenbrock-W method ROS2 of Verwer, Spee, Blom and Hundsdorfer (SIAM J. Sci. Comput.
20(4), 1999), compiled with numba:

* it is L-stable, so the fast pressure and contact modes are damped instead of ringing;
* it is of order two for *any* matrix W, so a finite-difference (even block-diagonal or
  slightly stale) Jacobian costs accuracy nothing in order, only in error constant;
* it is linearly implicit: two solves with one LU factorisation per step, no Newton loop,
  hence a fixed, predictable cost per step, which is what a real-time emulator needs.

Inputs are held constant over each step (zero-order hold). Callers align steps with the
1 ms command grid so that every input step falls on a step boundary, which is the
breakpoint handling an adaptive solver would otherwise need.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: Diagonal coefficient of ROS2: gamma = 1 + 1/sqrt(2) gives L-stability.
GAMMA = 1.0 + 1.0 / np.sqrt(2.0)

#: Relative perturbation for the forward-difference Jacobian (about sqrt(machine eps)).
FD_RELATIVE_STEP = 1.5e-8


@njit(cache=True)
def lu_factor(a: np.ndarray, piv: np.ndarray) -> None:
    """Factorise the small dense matrix ``a`` in place (Doolittle, partial pivoting)."""
    n = a.shape[0]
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


@njit(cache=True)
def lu_solve(lu: np.ndarray, piv: np.ndarray, b: np.ndarray) -> None:
    """Solve ``A x = b`` in place in ``b`` with the factors from :func:`lu_factor`."""
    n = lu.shape[0]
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


@njit(cache=True)
def ros2_step(rhs, x, u, p, scale, h):  # type: ignore[no-untyped-def]
    """Advance ``dx/dt = rhs(x, u, p)`` by one ROS2 step of length ``h``.

    Parameters
    ----------
    rhs : numba-compiled function
        Right-hand side ``rhs(x, u, p) -> dx/dt`` (float64 arrays, SI units).
    x : ndarray, shape (n,)
        State at the start of the step.
    u : ndarray
        Inputs, held constant over the step.
    p : ndarray
        Packed model parameters.
    scale : ndarray, shape (n,)
        Typical magnitude of each state, used for the finite-difference perturbation
        so that pressures in Pa and positions in m are perturbed alike.
    h : float
        Step length in s.

    Returns
    -------
    ndarray, shape (n,)
        State at the end of the step.
    """
    n = x.shape[0]
    f0 = rhs(x, u, p)
    w = np.empty((n, n))
    xp = x.copy()
    for j in range(n):
        dj = FD_RELATIVE_STEP * max(abs(x[j]), scale[j])
        xp[j] = x[j] + dj
        fj = rhs(xp, u, p)
        xp[j] = x[j]
        for i in range(n):
            w[i, j] = -GAMMA * h * (fj[i] - f0[i]) / dj
        w[j, j] += 1.0
    piv = np.empty(n, dtype=np.int64)
    lu_factor(w, piv)
    k1 = f0.copy()
    lu_solve(w, piv, k1)
    f1 = rhs(x + h * k1, u, p)
    k2 = f1 - 2.0 * k1
    lu_solve(w, piv, k2)
    return x + h * (1.5 * k1 + 0.5 * k2)
