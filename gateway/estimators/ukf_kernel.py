"""The UKF clutch-pressure estimator's tick as one compiled call (the ``compiled`` backend).

:func:`ukf_step` does in one numba call what the ``filterpy`` backend
(:mod:`clutch_gateway.gateway.estimators.ukf_filterpy`) does with filterpy's
:class:`~filterpy.kalman.UnscentedKalmanFilter` and the Python state machines of
:mod:`~clutch_gateway.gateway.estimators.kiss_detector`,
:mod:`~clutch_gateway.gateway.estimators.monitor` and
:mod:`~clutch_gateway.gateway.estimators.supervisor`, in the same order and with the same
formulas (docs/estimators.md, "Backends"):

* Van der Merwe's scaled sigma points (upper Cholesky factor, :func:`merwe_sigmas`), their
  propagation through the reduced actuator model (the compiled
  :func:`~clutch_gateway.gateway.estimators.actuator_model._propagate`), the unscented
  transform and the prior's sigma points, as filterpy's ``predict``;
* the innovation gate with its forced sample, filterpy's ``update`` and the consider
  update of xi while the valve regulates (``UkfEstimator._hold_kiss_factor``);
* the constraints (clip) and the covariance check of ``_healthy_or_repaired`` with the
  base's ``_repair_covariance`` behind it (symmetry, Cholesky of P - floor I, else the
  eigenvalue floor), the divergence check and the re-initialisation;
* the kiss watch and its step detector (ring buffers for the deques), with the kiss
  taken in at the step's onset and the ticks since run again;
* the NIS window, the frozen-PS4 count, the rollback point with its pending ticks, the
  open-loop fallback and the restart;
* the estimate's projection at the retracted stop (``UkfEstimator._clutch_pressure``) and
  the release watch's floor under it
  (:class:`~clutch_gateway.gateway.estimators.release_watch.ReleaseWatch`).

All of an estimator's state, constants and scratch space live in two flat buffers, one
float64 (:data:`FLOAT_FIELDS`) and one int64 (:data:`INT_FIELDS`), built once by :class:`KernelState`: a numba
call costs about 0.15 us per array argument on this machine, so two arrays instead of
twenty-odd save some 3 us per tick. The fixed part of each buffer has compile-time offsets
(the ``F_*`` and ``I_*`` constants); the parts whose length depends on the tuning (the
windows, the parameter vector) start at offsets stored in the int buffer. A jitclass would
hold the state more readably, but it cannot be cached, and every start of the gateway would
compile it again.

Units are the filter's (MPa, mm: docs/models.md §9.4) inside; the pressure and std
returned are Pa.
"""

from __future__ import annotations

import math
import time

import numpy as np
from numpy.typing import NDArray

from clutch_gateway.dbc.kernels import njit
from clutch_gateway.gateway.estimators.actuator_model import CLUTCH, OUTPUT, _propagate, wide_open_at
from clutch_gateway.gateway.estimators.release_watch import STROKING

#: Number of filter states: p_p, p_o, x_c, p_c, theta, p_s, xi.
N = 7
#: Number of sigma points, 2n + 1.
NS = 2 * N + 1
_PISTON, _LINE, _KISS = 2, 5, 6
#: A posterior piston position (mm) at or below which the piston is on its retracted stop.
AT_STOP = 1.0e-4
#: Relative asymmetry of a covariance the base's repair lets pass (gateway/estimators/base.py).
ASYMMETRY_TOLERANCE = 1e-9
_PA_PER_MPA = 1.0e6

#: Modes, as :class:`~clutch_gateway.gateway.estimators.supervisor.Mode` in this order.
STARTING, FILTER, FALLBACK, RECOVERING, SETTLING = range(5)
#: Status codes, the DBC's (:class:`~clutch_gateway.gateway.estimators.base.Status`).
_INIT, _OK, _DEGRADED, _INVALID = range(4)


def _offsets(names: str, sizes: dict[str, int]) -> dict[str, int]:
    """Consecutive offsets of the named fields (size 1 unless in ``sizes``), then ``"end"``."""
    out: dict[str, int] = {}
    at = 0
    for name in names.split():
        out[name] = at
        at += sizes.get(name, 1)
    out["end"] = at
    return out


_FO = _offsets(
    # constants
    "C_SIGMA R GATE FLOOR CONVERGED MAX_TRACE MODEL_VAR FILL_MIN FILL_MAX KISS_MIN KISS_MAX "
    "STROKE WATCH_FROM REARM_BELOW LEAD GAIN_MAX DETECTION_VAR PRIOR_VAR THRESHOLD NIS_BOUND "
    "NIS_CLIP MODEL_STD REPORT_VAR RELEASE_OFF RELEASE_ON RELEASE_FLOW RELEASE_MAX SPRING "
    "WM WC QD X0 P0 LOWER UPPER SCALE "
    # scalar state
    "PREV_CURRENT INNOVATION INNOVATION_VAR HOLD TRUSTED_VAR FALLBACK_VAR NIS_TOTAL REPEAT_LAST "
    "HEIGHT RISE MISFIT RELEASE_LEVEL RELEASE_HELD_FOR "
    # vector state and scratch
    "X P TRUSTED MODEL SIG SIGF SIGP XPRIOR PPRIOR GAIN PXZ PARTIALS",
    {"WM": NS, "WC": NS, "QD": N, "X0": N, "P0": N * N, "LOWER": N, "UPPER": N, "SCALE": 4, "X": N,
     "P": N * N, "TRUSTED": N, "MODEL": N, "SIG": NS * N, "SIGF": NS * N, "SIGP": NS * N, "XPRIOR": N,
     "PPRIOR": N * N, "GAIN": N, "PXZ": N, "PARTIALS": 64},
)
_IO = _offsets(
    # state
    "HAVE_PREV MODE SKIPS GATED FORCED SEEN NIS_NEXT NIS_SAMPLES NIS_OUTLIERS REPEAT_RUN "
    "DET_COUNT DET_HEAD REC_COUNT REC_HEAD PEND_COUNT RELEASE RELEASE_HELD "
    # counters, in the order of COUNTERS
    "REPAIRS REJECTIONS ALARMS REINITS KISSES "
    # constants and the offsets of the variable parts of the float buffer
    "MAX_SKIPS FROZEN_LIMIT NIS_WINDOW MAX_PENDING FIT STEP "
    "O_PARAMS O_NIS O_DET O_HROW O_RESIDUAL O_EXTRAP O_RECX O_RECP O_RECU O_PEND O_WINDOW",
    {},
)
#: Offsets of the float buffer's fixed fields, by name (``"end"``: where the variable parts start).
FLOAT_FIELDS: dict[str, int] = _FO
#: Offsets of the int buffer's fields, by name.
INT_FIELDS: dict[str, int] = _IO
#: The counters the kernel keeps, by their name in
#: :class:`~clutch_gateway.gateway.estimators.base.EstimatorStats`, in buffer order.
COUNTERS: tuple[str, ...] = ("covariance_repairs", "nis_rejections", "nis_alarms", "reinits", "kiss_points")

# numba reads module globals as compile-time constants: the offsets as plain ints.
F_C_SIGMA, F_R, F_GATE, F_FLOOR, F_CONVERGED, F_MAX_TRACE = (_FO[k] for k in (
    "C_SIGMA", "R", "GATE", "FLOOR", "CONVERGED", "MAX_TRACE"))
F_MODEL_VAR, F_FILL_MIN, F_FILL_MAX, F_KISS_MIN, F_KISS_MAX = (_FO[k] for k in (
    "MODEL_VAR", "FILL_MIN", "FILL_MAX", "KISS_MIN", "KISS_MAX"))
F_STROKE, F_WATCH_FROM, F_REARM_BELOW, F_LEAD, F_GAIN_MAX = (_FO[k] for k in (
    "STROKE", "WATCH_FROM", "REARM_BELOW", "LEAD", "GAIN_MAX"))
F_DETECTION_VAR, F_PRIOR_VAR, F_THRESHOLD, F_NIS_BOUND, F_NIS_CLIP, F_MODEL_STD = (_FO[k] for k in (
    "DETECTION_VAR", "PRIOR_VAR", "THRESHOLD", "NIS_BOUND", "NIS_CLIP", "MODEL_STD"))
F_REPORT_VAR = _FO["REPORT_VAR"]
F_RELEASE_OFF, F_RELEASE_ON, F_RELEASE_FLOW, F_RELEASE_MAX, F_SPRING = (_FO[k] for k in (
    "RELEASE_OFF", "RELEASE_ON", "RELEASE_FLOW", "RELEASE_MAX", "SPRING"))
F_RELEASE_LEVEL, F_RELEASE_HELD_FOR = _FO["RELEASE_LEVEL"], _FO["RELEASE_HELD_FOR"]
F_WM, F_WC, F_QD, F_X0, F_P0, F_LOWER, F_UPPER, F_SCALE = (_FO[k] for k in (
    "WM", "WC", "QD", "X0", "P0", "LOWER", "UPPER", "SCALE"))
F_PREV_CURRENT, F_INNOVATION, F_INNOVATION_VAR, F_HOLD = (_FO[k] for k in (
    "PREV_CURRENT", "INNOVATION", "INNOVATION_VAR", "HOLD"))
F_TRUSTED_VAR, F_FALLBACK_VAR, F_NIS_TOTAL, F_REPEAT_LAST = (_FO[k] for k in (
    "TRUSTED_VAR", "FALLBACK_VAR", "NIS_TOTAL", "REPEAT_LAST"))
F_HEIGHT, F_RISE, F_MISFIT = (_FO[k] for k in ("HEIGHT", "RISE", "MISFIT"))
F_X, F_P, F_TRUSTED, F_MODEL, F_SIG, F_SIGF, F_SIGP = (_FO[k] for k in (
    "X", "P", "TRUSTED", "MODEL", "SIG", "SIGF", "SIGP"))
F_XPRIOR, F_PPRIOR, F_GAIN, F_PXZ, F_PARTIALS = (_FO[k] for k in (
    "XPRIOR", "PPRIOR", "GAIN", "PXZ", "PARTIALS"))
F_FIXED = _FO["end"]

I_HAVE_PREV, I_MODE, I_SKIPS, I_GATED, I_FORCED, I_SEEN = (_IO[k] for k in (
    "HAVE_PREV", "MODE", "SKIPS", "GATED", "FORCED", "SEEN"))
I_NIS_NEXT, I_NIS_SAMPLES, I_NIS_OUTLIERS, I_REPEAT_RUN = (_IO[k] for k in (
    "NIS_NEXT", "NIS_SAMPLES", "NIS_OUTLIERS", "REPEAT_RUN"))
I_DET_COUNT, I_DET_HEAD, I_REC_COUNT, I_REC_HEAD, I_PEND_COUNT = (_IO[k] for k in (
    "DET_COUNT", "DET_HEAD", "REC_COUNT", "REC_HEAD", "PEND_COUNT"))
I_RELEASE, I_RELEASE_HELD = (_IO[k] for k in ("RELEASE", "RELEASE_HELD"))
I_REPAIRS, I_REJECTIONS, I_ALARMS, I_REINITS, I_KISSES = (_IO[k] for k in (
    "REPAIRS", "REJECTIONS", "ALARMS", "REINITS", "KISSES"))
I_MAX_SKIPS, I_FROZEN_LIMIT, I_NIS_WINDOW, I_MAX_PENDING, I_FIT, I_STEP = (_IO[k] for k in (
    "MAX_SKIPS", "FROZEN_LIMIT", "NIS_WINDOW", "MAX_PENDING", "FIT", "STEP"))
I_O_PARAMS, I_O_NIS, I_O_DET, I_O_HROW, I_O_RESIDUAL, I_O_EXTRAP = (_IO[k] for k in (
    "O_PARAMS", "O_NIS", "O_DET", "O_HROW", "O_RESIDUAL", "O_EXTRAP"))
I_O_RECX, I_O_RECP, I_O_RECU, I_O_PEND, I_O_WINDOW = (_IO[k] for k in (
    "O_RECX", "O_RECP", "O_RECU", "O_PEND", "O_WINDOW"))
I_SIZE = _IO["end"]


# --- linear algebra at n = 7 --------------------------------------------------------------


@njit(cache=True)
def merwe_sigmas(x: NDArray[np.float64], P: NDArray[np.float64], c: float,
                 out: NDArray[np.float64]) -> bool:
    """Fill ``out`` with ``x``, ``x + U_k``, ``x - U_k`` for ``U^T U = c P``; False if ``c P`` is not PD.

    These are filterpy's :class:`~filterpy.kalman.MerweScaledSigmaPoints` with its default
    upper Cholesky square root. The factorisation is the textbook row-oriented one (Golub
    & Van Loan, Algorithm 4.2.1), written out because LAPACK's call overhead is most of the
    cost at n = 7.
    """
    n = x.shape[0]
    U = np.zeros((n, n))
    for j in range(n):
        d = c * P[j, j]
        for k in range(j):
            d -= U[k, j] * U[k, j]
        if not d > 0.0:
            return False
        U[j, j] = math.sqrt(d)
        for i in range(j + 1, n):
            e = c * P[j, i]
            for k in range(j):
                e -= U[k, j] * U[k, i]
            U[j, i] = e / U[j, j]
    for i in range(n):
        out[0, i] = x[i]
    for k in range(n):
        for i in range(n):
            out[k + 1, i] = x[i] + U[k, i]
            out[n + k + 1, i] = x[i] - U[k, i]
    return True


@njit(cache=True)
def _positive_definite_above(P: NDArray[np.float64], floor: float) -> bool:
    """Whether ``P - floor I`` has a Cholesky factor (numpy's ``cholesky`` succeeds on it)."""
    n = P.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        d = P[j, j] - floor
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return False
        L[j, j] = math.sqrt(d)
        for i in range(j + 1, n):
            e = P[i, j]
            for k in range(j):
                e -= L[i, k] * L[j, k]
            L[i, j] = e / L[j, j]
    return True


@njit(cache=True)
def symmetric_eigen(A: NDArray[np.float64], w: NDArray[np.float64], V: NDArray[np.float64]) -> None:
    """Eigenvalues (ascending, into ``w``) and eigenvectors (columns of ``V``) of symmetric ``A``.

    The cyclic Jacobi method (Golub & Van Loan, *Matrix Computations*, 4th ed., Algorithm
    8.5.3), to an off-diagonal norm below 1e-17 of ``A``'s: at n = 7 as accurate as LAPACK's
    ``dsyevd`` in absolute terms (what the eigenvalue floor needs), and numba compiles it in
    a fraction of the time its ``np.linalg.eigh`` takes. ``A`` is overwritten.
    """
    n = A.shape[0]
    V[:, :] = 0.0
    norm2 = 0.0
    for i in range(n):
        V[i, i] = 1.0
        for j in range(n):
            norm2 += A[i, j] * A[i, j]
    for _ in range(64):
        off = 0.0
        for i in range(n):
            for j in range(i + 1, n):
                off += A[i, j] * A[i, j]
        if not off > 1e-34 * norm2:
            break
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = A[p, q]
                if apq == 0.0:
                    continue
                tau = (A[q, q] - A[p, p]) / (2.0 * apq)
                root = math.sqrt(1.0 + tau * tau)
                t = 1.0 / (tau + root) if tau >= 0.0 else -1.0 / (root - tau)
                c = 1.0 / math.sqrt(1.0 + t * t)
                s = t * c
                for k in range(n):
                    akp, akq = A[k, p], A[k, q]
                    A[k, p] = c * akp - s * akq
                    A[k, q] = s * akp + c * akq
                for k in range(n):
                    apk, aqk = A[p, k], A[q, k]
                    A[p, k] = c * apk - s * aqk
                    A[q, k] = s * apk + c * aqk
                for k in range(n):
                    vkp, vkq = V[k, p], V[k, q]
                    V[k, p] = c * vkp - s * vkq
                    V[k, q] = s * vkp + c * vkq
    for i in range(n):
        w[i] = A[i, i]
    # Insertion sort, the eigenvectors with their eigenvalues.
    for i in range(1, n):
        j = i
        while j > 0 and w[j - 1] > w[j]:
            w[j - 1], w[j] = w[j], w[j - 1]
            for k in range(n):
                V[k, j - 1], V[k, j] = V[k, j], V[k, j - 1]
            j -= 1


@njit(cache=True)
def _constrain(fb: NDArray[np.float64], ib: NDArray[np.int64]) -> bool:
    """Clip x to its bounds, check P or repair it (``_healthy_or_repaired``); False if P is not finite.

    ``P`` is left as it is when it is symmetric to rounding and ``P - floor I`` has a
    Cholesky factor; otherwise the base's repair: symmetrised, eigenvalues below ``floor``
    raised to it (:func:`symmetric_eigen`), counted when it changed more than rounding.
    One function, not two: numba re-optimises every callee inlined into a caller, and each
    level of calls costs the first compile seconds.
    """
    for i in range(N):
        v = fb[F_X + i]
        if v < fb[F_LOWER + i]:
            fb[F_X + i] = fb[F_LOWER + i]
        elif v > fb[F_UPPER + i]:
            fb[F_X + i] = fb[F_UPPER + i]
    P = _mat(fb, F_P, N, N)
    floor = fb[F_FLOOR]
    n = N
    scale = 0.0
    asym = 0.0
    for i in range(n):
        for j in range(n):
            if not math.isfinite(P[i, j]):
                return False
            scale = max(scale, abs(P[i, j]))
            asym = max(asym, abs(P[i, j] - P[j, i]))
    if scale == 0.0:
        scale = 1.0
    if asym <= ASYMMETRY_TOLERANCE * scale and _positive_definite_above(P, floor):
        return True
    sym = np.empty((n, n))
    sym_scale = 0.0
    for i in range(n):
        for j in range(n):
            sym[i, j] = 0.5 * (P[i, j] + P[j, i])
            sym_scale = max(sym_scale, abs(sym[i, j]))
    if sym_scale == 0.0:
        sym_scale = 1.0
    asymmetric = asym > ASYMMETRY_TOLERANCE * sym_scale
    eigval = np.empty(n)
    eigvec = np.empty((n, n))
    symmetric_eigen(sym.copy(), eigval, eigvec)
    if eigval[0] >= floor:
        if asymmetric:
            ib[I_REPAIRS] += 1
            P[:, :] = sym
        return True
    ib[I_REPAIRS] += 1
    for m in range(n):
        eigval[m] = max(eigval[m], floor)
    for i in range(n):
        for j in range(i, n):
            c = 0.0
            for m in range(n):
                c += (eigvec[i, m] * eigval[m]) * eigvec[j, m]
            P[i, j] = c
            P[j, i] = c
    return True


@njit(cache=True)
def _fsum(values: NDArray[np.float64], partials: NDArray[np.float64]) -> float:
    """``math.fsum(values)``: Shewchuk's exact partials, rounded as CPython rounds them."""
    n = 0
    for v in values:
        x = v
        i = 0
        for j in range(n):
            y = partials[j]
            if abs(x) < abs(y):
                x, y = y, x
            hi = x + y
            lo = y - (hi - x)
            if lo != 0.0:
                partials[i] = lo
                i += 1
            x = hi
        partials[i] = x
        n = i + 1
    hi = 0.0
    if n > 0:
        n -= 1
        hi = partials[n]
        lo = 0.0
        while n > 0:
            x = hi
            n -= 1
            y = partials[n]
            hi = x + y
            yr = hi - x
            lo = y - yr
            if lo != 0.0:
                break
        if n > 0 and ((lo < 0.0 and partials[n - 1] < 0.0) or (lo > 0.0 and partials[n - 1] > 0.0)):
            y = lo * 2.0
            x = hi + y
            yr = x - hi
            if y == yr:
                hi = x
    return float(hi)


# --- views of the buffers -----------------------------------------------------------------


@njit(cache=True)
def _mat(fb: NDArray[np.float64], at: int, rows: int, cols: int) -> NDArray[np.float64]:
    return fb[at:at + rows * cols].reshape((rows, cols))


@njit(cache=True)
def _params(fb: NDArray[np.float64], ib: NDArray[np.int64]) -> NDArray[np.float64]:
    return fb[ib[I_O_PARAMS]:ib[I_O_NIS]]


# --- the supervisor's monitors ------------------------------------------------------------


@njit(cache=True)
def _nis_add(fb: NDArray[np.float64], ib: NDArray[np.int64], nis: float) -> bool:
    """``NisMonitor.add``: take one NIS into the window; whether its sum exceeds the bound."""
    clip = fb[F_NIS_CLIP]
    window = ib[I_NIS_WINDOW]
    ring = fb[ib[I_O_NIS]:ib[I_O_NIS] + window]
    value = nis if nis < clip else clip
    i = ib[I_NIS_NEXT]
    old = ring[i]
    ib[I_NIS_OUTLIERS] += int(value == clip) - int(old == clip)
    fb[F_NIS_TOTAL] += value - old
    ring[i] = value
    ib[I_NIS_NEXT] = i + 1 if i + 1 < window else 0
    if ib[I_NIS_NEXT] == 0:
        # A running sum of add/subtract pairs drifts by rounding: re-sum once per lap.
        fb[F_NIS_TOTAL] = _fsum(ring, fb[F_PARTIALS:F_PARTIALS + 64])
    ib[I_NIS_SAMPLES] += 1
    return bool(fb[F_NIS_TOTAL] > fb[F_NIS_BOUND])


@njit(cache=True)
def _nis_reset(fb: NDArray[np.float64], ib: NDArray[np.int64]) -> None:
    fb[ib[I_O_NIS]:ib[I_O_NIS] + ib[I_NIS_WINDOW]] = 0.0
    ib[I_NIS_NEXT] = 0
    ib[I_NIS_SAMPLES] = 0
    ib[I_NIS_OUTLIERS] = 0
    fb[F_NIS_TOTAL] = 0.0


@njit(cache=True)
def _frozen(fb: NDArray[np.float64], ib: NDArray[np.int64], z: float) -> bool:
    """``RepeatCounter.add``: whether the last ``frozen_samples`` samples were all equal."""
    if z == fb[F_REPEAT_LAST]:
        ib[I_REPEAT_RUN] += 1
    else:
        ib[I_REPEAT_RUN] = 1
        fb[F_REPEAT_LAST] = z
    limit = ib[I_FROZEN_LIMIT]
    return bool(0 < limit <= ib[I_REPEAT_RUN])


# --- the kiss watch -----------------------------------------------------------------------


@njit(cache=True)
def _detector_clear(fb: NDArray[np.float64], ib: NDArray[np.int64]) -> None:
    ib[I_DET_COUNT] = 0
    ib[I_DET_HEAD] = 0
    fb[F_HEIGHT] = fb[F_RISE] = fb[F_MISFIT] = math.nan


@njit(cache=True)
def _detector_add(fb: NDArray[np.float64], ib: NDArray[np.int64], z: float) -> bool:
    """``KissStepDetector.add``: the least-squares step height of the window, and the spike checks."""
    fit, step = ib[I_FIT], ib[I_STEP]
    n = fit + step
    ring = fb[ib[I_O_DET]:ib[I_O_DET] + n]
    count, head = ib[I_DET_COUNT], ib[I_DET_HEAD]
    if count < n:
        ring[(head + count) % n] = z
        ib[I_DET_COUNT] = count + 1
        if count + 1 < n:
            return False
    else:
        ring[head] = z
        ib[I_DET_HEAD] = (head + 1) % n
    head = ib[I_DET_HEAD]
    window = fb[ib[I_O_WINDOW]:ib[I_O_WINDOW] + n]
    for k in range(n):
        window[k] = ring[(head + k) % n]
    row = fb[ib[I_O_HROW]:ib[I_O_HROW] + n]
    height = 0.0
    for j in range(n):
        height += row[j] * window[j]
    fb[F_HEIGHT] = height
    t = fb[F_THRESHOLD]
    if height <= t:
        # The checks against a spike only matter for a step: most ticks skip them.
        fb[F_RISE] = fb[F_MISFIT] = math.nan
        return False
    extrapolate = _mat(fb, ib[I_O_EXTRAP], step, fit)
    rise = math.inf
    for i in range(step):
        ramp = 0.0
        for j in range(fit):
            ramp += extrapolate[i, j] * window[j]
        rise = min(rise, window[fit + i] - ramp)
    residual = _mat(fb, ib[I_O_RESIDUAL], n, n)
    misfit = 0.0
    for i in range(n):
        r = 0.0
        for j in range(n):
            r += residual[i, j] * window[j]
        misfit = max(misfit, abs(r))
    fb[F_RISE] = rise
    fb[F_MISFIT] = misfit
    return bool(rise > 0.5 * t and misfit < 1.5 * t)


@njit(cache=True)
def _recent_clear(ib: NDArray[np.int64]) -> None:
    ib[I_REC_COUNT] = 0
    ib[I_REC_HEAD] = 0


@njit(cache=True)
def _remember(fb: NDArray[np.float64], ib: NDArray[np.int64], held: float, dt: float, z: float) -> None:
    """``KissWatch.remember``: keep this tick's prior and inputs, the last ``step`` of them."""
    cap = ib[I_STEP]
    count, head = ib[I_REC_COUNT], ib[I_REC_HEAD]
    if count < cap:
        slot = (head + count) % cap
        ib[I_REC_COUNT] = count + 1
    else:
        slot = head
        ib[I_REC_HEAD] = (head + 1) % cap
    fb[ib[I_O_RECX] + slot * N:ib[I_O_RECX] + (slot + 1) * N] = fb[F_X:F_X + N]
    fb[ib[I_O_RECP] + slot * N * N:ib[I_O_RECP] + (slot + 1) * N * N] = fb[F_P:F_P + N * N]
    u = ib[I_O_RECU] + 3 * slot
    fb[u] = held
    fb[u + 1] = dt
    fb[u + 2] = z


@njit(cache=True)
def _wide_open(fb: NDArray[np.float64], x: NDArray[np.float64], p: NDArray[np.float64]) -> bool:
    return wide_open_at(x[0] * _PA_PER_MPA, x[OUTPUT] * _PA_PER_MPA, x[_LINE] * _PA_PER_MPA, p)


@njit(cache=True)
def _arm(fb: NDArray[np.float64], ib: NDArray[np.int64], p: NDArray[np.float64]) -> bool:
    """``KissWatch.arm`` on the filter's prior: whether this tick's fill is watched; the hold."""
    x = fb[F_X:F_X + N]
    if x[_PISTON] < fb[F_REARM_BELOW]:
        ib[I_SEEN] = 0
        fb[F_HOLD] = 0.0
    watching = ib[I_SEEN] == 0 and x[_PISTON] > fb[F_WATCH_FROM] and not _wide_open(fb, x, p)
    if watching:
        ahead = (x[_PISTON] + 3.0 * math.sqrt(fb[F_P + _PISTON * N + _PISTON]) + fb[F_LEAD]) / fb[F_STROKE]
        fb[F_HOLD] = max(fb[F_HOLD], min(ahead, fb[F_GAIN_MAX]))
    return watching


# --- the filter ---------------------------------------------------------------------------


@njit(cache=True)
def _predict(fb: NDArray[np.float64], ib: NDArray[np.int64], held: float, dt: float) -> bool:
    """filterpy's ``predict`` with Q = diag(q^2 dt): False where a covariance is not PD."""
    x = fb[F_X:F_X + N]
    P = _mat(fb, F_P, N, N)
    sig = _mat(fb, F_SIG, NS, N)
    sigf = _mat(fb, F_SIGF, NS, N)
    p = _params(fb, ib)
    if not merwe_sigmas(x, P, fb[F_C_SIGMA], sig):
        return False
    _propagate(sig, fb[F_SCALE:F_SCALE + 4], held, dt, p, fb[F_FILL_MIN], fb[F_FILL_MAX], fb[F_KISS_MIN],
               fb[F_KISS_MAX], fb[F_HOLD], sigf)
    wm = fb[F_WM:F_WM + NS]
    wc = fb[F_WC:F_WC + NS]
    for j in range(N):
        m = 0.0
        for i in range(NS):
            m += wm[i] * sigf[i, j]
        x[j] = m
    for a in range(N):
        for b in range(a, N):
            c = 0.0
            for i in range(NS):
                c += (sigf[i, a] - x[a]) * (wc[i] * (sigf[i, b] - x[b]))
            P[a, b] = c
            P[b, a] = c
    for i in range(N):
        P[i, i] += fb[F_QD + i] * dt
    # The prior's own sigma points, which filterpy's update draws its statistics from.
    return merwe_sigmas(x, P, fb[F_C_SIGMA], _mat(fb, F_SIGP, NS, N))


@njit(cache=True)
def _innovate(fb: NDArray[np.float64], z: float) -> float:
    """The innovation of ``z`` and its variance from the prior (h is linear); its NIS."""
    y = z - fb[F_X + OUTPUT]
    fb[F_INNOVATION] = y
    fb[F_INNOVATION_VAR] = fb[F_P + OUTPUT * N + OUTPUT] + fb[F_R]
    return float(y * y / fb[F_INNOVATION_VAR])


@njit(cache=True)
def _correct(fb: NDArray[np.float64], ib: NDArray[np.int64], z: float) -> None:
    """filterpy's ``update`` with ``z``, xi held as a consider parameter while the valve regulates."""
    x = fb[F_X:F_X + N]
    P = _mat(fb, F_P, N, N)
    sigp = _mat(fb, F_SIGP, NS, N)
    wm = fb[F_WM:F_WM + NS]
    wc = fb[F_WC:F_WC + NS]
    # h is linear (p_o is a state): the sigma points' measurements are their p_o.
    zp = 0.0
    for i in range(NS):
        zp += wm[i] * sigp[i, OUTPUT]
    s = 0.0
    for i in range(NS):
        d = sigp[i, OUTPUT] - zp
        s += wc[i] * d * d
    s += fb[F_R]
    pxz = fb[F_PXZ:F_PXZ + N]
    gain = fb[F_GAIN:F_GAIN + N]
    for j in range(N):
        c = 0.0
        for i in range(NS):
            c += wc[i] * (sigp[i, j] - x[j]) * (sigp[i, OUTPUT] - zp)
        pxz[j] = c
        gain[j] = c * (1.0 / s)
    y = z - zp
    if wide_open_at(x[0] * _PA_PER_MPA, x[OUTPUT] * _PA_PER_MPA, x[_LINE] * _PA_PER_MPA, _params(fb, ib)):
        for i in range(N):
            x[i] += gain[i] * y
        for i in range(N):
            for j in range(N):
                P[i, j] -= gain[i] * (s * gain[j])
        return
    # The consider update (UkfEstimator._hold_kiss_factor): the gain's xi row zeroed, the
    # covariance by the general update for any gain with filterpy's Pxz = K S.
    for i in range(N):
        pxz[i] = gain[i] * s
    gain[_KISS] = 0.0
    for i in range(N):
        x[i] += gain[i] * y
    for i in range(N):
        for j in range(N):
            P[i, j] = P[i, j] - gain[i] * pxz[j] - pxz[i] * gain[j] + (gain[i] * s) * gain[j]


@njit(cache=True)
def _place_kiss(fb: NDArray[np.float64], ib: NDArray[np.int64]) -> bool:
    """``KissWatch.onset`` and ``UkfEstimator._place_kiss``: the kiss taken in at the step's onset,
    the ticks since run again. False if the filter failed on the way."""
    fb[F_HOLD] = 0.0
    cap, count, head = ib[I_STEP], ib[I_REC_COUNT], ib[I_REC_HEAD]
    x = fb[F_X:F_X + N]
    P = _mat(fb, F_P, N, N)
    x[:] = fb[ib[I_O_RECX] + head * N:ib[I_O_RECX] + (head + 1) * N]
    P[:, :] = _mat(fb, ib[I_O_RECP] + head * N * N, N, N)
    P[_KISS, :] = 0.0
    P[:, _KISS] = 0.0
    P[_KISS, _KISS] = fb[F_PRIOR_VAR]
    # The linear measurement xi - x_c / stroke = 0, a Kalman update in Joseph form.
    h = fb[F_PXZ:F_PXZ + N]
    h[:] = 0.0
    h[_KISS] = 1.0
    h[_PISTON] = -1.0 / fb[F_STROKE]
    gain = fb[F_GAIN:F_GAIN + N]
    hph = 0.0
    hx = 0.0
    for i in range(N):
        c = 0.0
        for j in range(N):
            c += P[i, j] * h[j]
        gain[i] = c
        hph += h[i] * c
        hx += h[i] * x[i]
    variance = fb[F_DETECTION_VAR]
    for i in range(N):
        gain[i] = gain[i] / (hph + variance)
    for i in range(N):
        x[i] = x[i] - gain[i] * hx
    keep = np.empty((N, N))
    for i in range(N):
        for j in range(N):
            keep[i, j] = (1.0 if i == j else 0.0) - gain[i] * h[j]
    kp = np.empty((N, N))
    for i in range(N):
        for j in range(N):
            c = 0.0
            for m in range(N):
                c += keep[i, m] * P[m, j]
            kp[i, j] = c
    for i in range(N):
        for j in range(N):
            c = 0.0
            for m in range(N):
                c += kp[i, m] * keep[j, m]
            P[i, j] = c + variance * (gain[i] * gain[j])
    if not _constrain(fb, ib):
        return False
    for j in range(count):
        u = ib[I_O_RECU] + 3 * ((head + j) % cap)
        if not _predict(fb, ib, fb[u], fb[u + 1]):
            return False
        _innovate(fb, fb[u + 2])
        _correct(fb, ib, fb[u + 2])
        if not _constrain(fb, ib):
            return False
    _recent_clear(ib)
    ib[I_SEEN] = 1
    ib[I_KISSES] += 1
    return True


@njit(cache=True)
def _filter_step(fb: NDArray[np.float64], ib: NDArray[np.int64], held: float, dt: float, z: float,
                 sampled: bool) -> int:
    """``UkfEstimator._filter_step``: 1 if the tick is flagged, 0 if not, -1 if the filter failed."""
    p = _params(fb, ib)
    watching = _arm(fb, ib, p)
    if sampled:
        _remember(fb, ib, held, dt, z)
    repairs = ib[I_REPAIRS]
    if not _predict(fb, ib, held, dt):
        return -1
    ib[I_GATED] = ib[I_FORCED] = 0
    if sampled:
        over = _innovate(fb, z) > fb[F_GATE]
        gated = over and ib[I_SKIPS] < ib[I_MAX_SKIPS]
        # Taken in only because the gate may not skip more in a row: not a tick to send ok.
        ib[I_GATED] = int(gated)
        ib[I_FORCED] = int(over and not gated)
        if gated:
            ib[I_SKIPS] += 1
            ib[I_REJECTIONS] += 1
        else:
            ib[I_SKIPS] = 0
            _correct(fb, ib, z)
    if not _constrain(fb, ib):
        return -1
    refused = ib[I_GATED] != 0 or ib[I_FORCED] != 0
    if not sampled or refused:
        # No evidence of a kiss, and the window would hold a step that is the sensor's.
        _detector_clear(fb, ib)
        _recent_clear(ib)
    elif _detector_add(fb, ib, z) and watching and not _place_kiss(fb, ib):
        return -1
    x = fb[F_X:F_X + N]
    if ib[I_SEEN] == 0 and x[_PISTON] >= max(x[_KISS], fb[F_HOLD]) * fb[F_STROKE]:
        ib[I_SEEN] = 1
    return int(refused or ib[I_REPAIRS] > repairs)


@njit(cache=True)
def _reset_watch(fb: NDArray[np.float64], ib: NDArray[np.int64]) -> None:
    """The filter restarts from its x (in the mode just set): a fresh window and rollback point, no kiss
    seen. The mode is not an argument: numba would compile this once per constant passed."""
    _nis_reset(fb, ib)
    fb[F_TRUSTED:F_TRUSTED + N] = fb[F_X:F_X + N]
    ib[I_PEND_COUNT] = 0
    ib[I_SKIPS] = 0
    ib[I_GATED] = ib[I_FORCED] = 0
    _detector_clear(fb, ib)
    _recent_clear(ib)
    ib[I_SEEN] = 0


@njit(cache=True)
def _model_output(fb: NDArray[np.float64]) -> tuple[float, float, int, bool]:
    return fb[F_MODEL + CLUTCH] * _PA_PER_MPA, fb[F_MODEL_STD], _DEGRADED, True


@njit(cache=True)
def _propagate_model(fb: NDArray[np.float64], ib: NDArray[np.int64], held: float, dt: float) -> None:
    """The open-loop model's state one interval on, with the kiss watch's hold (in place)."""
    m = _mat(fb, F_MODEL, 1, N)
    _propagate(m, fb[F_SCALE:F_SCALE + 4], held, dt, _params(fb, ib), fb[F_FILL_MIN], fb[F_FILL_MAX],
               fb[F_KISS_MIN], fb[F_KISS_MAX], fb[F_HOLD], m)


@njit(cache=True)
def _fallback_step(fb: NDArray[np.float64], ib: NDArray[np.int64], held: float, dt: float, z: float,
                   sampled: bool, frozen: bool) -> tuple[float, float, int, bool]:
    """One tick of the open-loop model; the filter restarts from it once PS4 agrees for a window."""
    _propagate_model(fb, ib, held, dt)
    if sampled:
        innovation = z - fb[F_MODEL + OUTPUT]
        variance = fb[F_FALLBACK_VAR]
        inconsistent = _nis_add(fb, ib, innovation * innovation / (variance + fb[F_MODEL_VAR]))
        fb[F_INNOVATION] = innovation
        fb[F_INNOVATION_VAR] = variance
        if ib[I_NIS_SAMPLES] >= ib[I_NIS_WINDOW] and not inconsistent and not frozen:
            fb[F_X:F_X + N] = fb[F_MODEL:F_MODEL + N]
            fb[F_P:F_P + N * N] = fb[F_P0:F_P0 + N * N]
            ib[I_MODE] = RECOVERING
            _reset_watch(fb, ib)
    return _model_output(fb)


@njit(cache=True)
def _enter_fallback(fb: NDArray[np.float64], ib: NDArray[np.int64]) -> tuple[float, float, int, bool]:
    """Start the open-loop model at the rollback point and run it through the pending ticks."""
    ib[I_ALARMS] += 1
    fb[F_MODEL:F_MODEL + N] = fb[F_TRUSTED:F_TRUSTED + N]
    for k in range(ib[I_PEND_COUNT]):
        u = ib[I_O_PEND] + 2 * k
        _propagate_model(fb, ib, fb[u], fb[u + 1])
    ib[I_PEND_COUNT] = 0
    variance = fb[F_TRUSTED_VAR]
    # Before the filter's first update there is no S yet: PS4's own noise is all it has.
    fb[F_FALLBACK_VAR] = variance if math.isfinite(variance) else fb[F_R]
    _nis_reset(fb, ib)
    ib[I_MODE] = FALLBACK
    return _model_output(fb)


@njit(cache=True)
def _reinitialise(fb: NDArray[np.float64], ib: NDArray[np.int64]) -> tuple[float, float, int, bool]:
    """Restart the diverged filter from its initial state and covariance (mode SETTLING)."""
    ib[I_REINITS] += 1
    fb[F_X:F_X + N] = fb[F_X0:F_X0 + N]
    fb[F_P:F_P + N * N] = fb[F_P0:F_P0 + N * N]
    ib[I_MODE] = SETTLING
    _reset_watch(fb, ib)
    fb[F_INNOVATION] = fb[F_INNOVATION_VAR] = math.nan
    return math.nan, math.nan, _INVALID, False


@njit(cache=True)
def ukf_step(fb: NDArray[np.float64], ib: NDArray[np.int64], current: float, z: float, sampled: bool,
             dt: float) -> tuple[float, float, int, bool, bool]:
    """One tick of ``UkfEstimator._step``: predict with the held current, update with PS4.

    Called from Python once per tick; everything below it is compiled into it.

    Parameters
    ----------
    fb, ib : ndarray
        The estimator's float64 and int64 buffers (:class:`KernelState`), updated in place.
    current : float
        This tick's solenoid current, A; the prediction uses the previous tick's (the rig
        applies a command over the millisecond after it reports it).
    z : float
        PS4, MPa; read only when ``sampled``.
    sampled : bool
        Whether PS4 is a new measurement (its input OK); a stale one is coasted on.
    dt : float
        Interval since the previous tick, s.

    Returns
    -------
    pressure, std : float
        The estimate and its std, Pa (NaN when the status is ``invalid``).
    status : int
        The estimator's own status (:class:`~clutch_gateway.gateway.estimators.base.Status`).
    model : bool
        Whether the value is the open-loop model's (source ``model``), not the filter's.
    counted : bool
        Whether a counter (:data:`COUNTERS`) changed: the caller copies them only then.
    """
    before = ib[I_REPAIRS] + ib[I_REJECTIONS] + ib[I_ALARMS] + ib[I_REINITS] + ib[I_KISSES]
    held = fb[F_PREV_CURRENT] if ib[I_HAVE_PREV] else current
    fb[F_PREV_CURRENT] = current
    ib[I_HAVE_PREV] = 1
    frozen = sampled and _frozen(fb, ib, z)
    if ib[I_MODE] == FALLBACK:
        out = _fallback_step(fb, ib, held, dt, z, sampled, frozen)
    else:
        flagged = _filter_step(fb, ib, held, dt, z, sampled)
        if flagged < 0:
            out = _reinitialise(fb, ib)
        else:
            out = _judge(fb, ib, held, dt, current, z, sampled, frozen, flagged != 0)
    after = ib[I_REPAIRS] + ib[I_REJECTIONS] + ib[I_ALARMS] + ib[I_REINITS] + ib[I_KISSES]
    return out[0], out[1], out[2], out[3], after != before


@njit(cache=True)
def _release_floor(fb: NDArray[np.float64], ib: NDArray[np.int64], current: float, z: float, sampled: bool,
                   piston: float, pressure: float, dt: float) -> float:
    """``ReleaseWatch.update``: the estimate to send (MPa) for the filter's ``pressure``."""
    if current >= fb[F_RELEASE_ON]:
        ib[I_RELEASE] = 0
    elif current < fb[F_RELEASE_OFF] and piston > fb[F_REARM_BELOW] and ib[I_RELEASE] == 0:
        ib[I_RELEASE] = 1
        fb[F_RELEASE_LEVEL] = fb[F_SPRING]
        fb[F_RELEASE_HELD_FOR] = 0.0
    ib[I_RELEASE_HELD] = 0
    if ib[I_RELEASE] == 0:
        return pressure
    if (sampled and z <= fb[F_RELEASE_FLOW]) or fb[F_RELEASE_HELD_FOR] > fb[F_RELEASE_MAX]:
        ib[I_RELEASE] = 0
        return pressure
    if piston > STROKING:
        fb[F_RELEASE_LEVEL] = min(pressure, fb[F_SPRING])
        return pressure
    fb[F_RELEASE_HELD_FOR] += dt
    ib[I_RELEASE_HELD] = int(pressure < fb[F_RELEASE_LEVEL])
    return max(pressure, float(fb[F_RELEASE_LEVEL]))


@njit(cache=True)
def _judge(fb: NDArray[np.float64], ib: NDArray[np.int64], held: float, dt: float, current: float, z: float,
           sampled: bool, frozen: bool, flagged: bool) -> tuple[float, float, int, bool]:
    """The end of a filter tick: divergence, convergence, the supervisor's watch, status, estimate."""
    x = fb[F_X:F_X + N]
    trace = 0.0
    for i in range(N):
        trace += fb[F_P + i * N + i]
    finite = True
    for i in range(N):
        finite = finite and math.isfinite(x[i])
    # A NaN fails both tests; the repair has already refused a non-finite P.
    if not (finite and trace <= fb[F_MAX_TRACE]):
        return _reinitialise(fb, ib)
    std = math.sqrt(fb[F_P + CLUTCH * N + CLUTCH])
    mode = ib[I_MODE]
    if std < fb[F_CONVERGED] and mode != FILTER:
        ib[I_MODE] = mode = FILTER
    # The supervisor's watch: judge the tick, move the rollback point.
    alarm = False
    if sampled and mode in (FILTER, RECOVERING):
        y = fb[F_INNOVATION]
        alarm = _nis_add(fb, ib, y * y / (fb[F_INNOVATION_VAR] + fb[F_MODEL_VAR])) or frozen
    if ib[I_NIS_OUTLIERS] == 0 or ib[I_PEND_COUNT] >= ib[I_MAX_PENDING]:
        fb[F_TRUSTED:F_TRUSTED + N] = x
        fb[F_TRUSTED_VAR] = fb[F_INNOVATION_VAR]
        ib[I_PEND_COUNT] = 0
    else:
        u = ib[I_O_PEND] + 2 * ib[I_PEND_COUNT]
        fb[u] = held
        fb[u + 1] = dt
        ib[I_PEND_COUNT] += 1
    if alarm:
        return _enter_fallback(fb, ib)
    if mode == STARTING:
        status = _INIT
    elif mode == RECOVERING:
        status = _DEGRADED
    elif mode == SETTLING:
        status = _INVALID
    else:
        status = _DEGRADED if flagged else _OK
    # The estimate of p_c projected onto the physical set: on its retracted stop the
    # chamber's pressure follows p_o within 10-60 us, so it is at most p_o there.
    pressure = x[CLUTCH]
    if x[_PISTON] <= AT_STOP:
        pressure = min(x[CLUTCH], x[OUTPUT])
    pressure = _release_floor(fb, ib, current, z, sampled, x[_PISTON], pressure, dt)
    return pressure * _PA_PER_MPA, math.sqrt(std * std + fb[F_REPORT_VAR]) * _PA_PER_MPA, status, False


class KernelState:
    """The two buffers of one estimator's compiled UKF, with named views of what is read outside.

    Parameters
    ----------
    n_params : int
        Length of the packed actuator parameter vector.
    nis_window : int
        Samples in the NIS window.
    fit_samples, step_samples : int
        The kiss detector's fit and step samples.

    Attributes
    ----------
    fb, ib : ndarray
        The float64 and int64 buffers :func:`ukf_step` works on.
    x, P : ndarray
        Views of the filter's state (7,) and covariance (7, 7), filter units.
    """

    def __init__(self, n_params: int, nis_window: int, fit_samples: int, step_samples: int) -> None:
        n = fit_samples + step_samples
        max_pending = 2 * nis_window
        sizes = {"O_PARAMS": n_params, "O_NIS": nis_window, "O_DET": n, "O_HROW": n, "O_RESIDUAL": n * n,
                 "O_EXTRAP": step_samples * fit_samples, "O_RECX": step_samples * N,
                 "O_RECP": step_samples * N * N, "O_RECU": 3 * step_samples, "O_PEND": 2 * max_pending,
                 "O_WINDOW": n}
        self.ib = np.zeros(I_SIZE, dtype=np.int64)
        at = F_FIXED
        for name, size in sizes.items():
            self.ib[_IO[name]] = at
            at += size
        self.fb = np.zeros(at)
        self.ib[I_NIS_WINDOW] = nis_window
        self.ib[I_MAX_PENDING] = max_pending
        self.ib[I_FIT] = fit_samples
        self.ib[I_STEP] = step_samples
        self.x = self.fb[F_X:F_X + N]
        self.P = self.fb[F_P:F_P + N * N].reshape(N, N)

    def vector(self, name: str, size: int) -> NDArray[np.float64]:
        """A view of the fixed float field ``name`` of ``size`` values."""
        at = _FO[name]
        return self.fb[at:at + size]

    def region(self, name: str, size: int) -> NDArray[np.float64]:
        """A view of the variable float region whose offset is the int field ``name``."""
        at = int(self.ib[_IO[name]])
        return self.fb[at:at + size]


def warm_up() -> float:
    """Compile (or load from numba's cache) every dispatcher of this kernel; seconds it took.

    The gateway calls it before its first tick, so that a first run's compile does not
    fall into the loop; a run with a warm cache (``NUMBA_CACHE_DIR``) loads in a fraction
    of the compile's time.
    """
    from clutch_gateway.gateway.estimators.base import EstimatorContext
    from clutch_gateway.gateway.estimators.ukf import UkfEstimator

    t0 = time.perf_counter()
    est = UkfEstimator("A", 1000.0, EstimatorContext())
    state = est.kernel_state
    if state is not None:
        ukf_step(state.fb, state.ib, 0.0, 0.0, True, 1e-3)
    return time.perf_counter() - t0
