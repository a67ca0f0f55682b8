"""How well a closed-loop run tracked its trajectory, per clutch (the UKF paper's Fig. 12 figures).

From a replay's per-tick series (PS3, the rig's clutch-pressure transducer, and the
estimate) and the controller's history of the same ticks (target, state):

* ``estimate``: the estimator's error against PS3 while the controller is on, over the
  ticks whose estimate has a value (``ok`` or ``degraded``; the paper reports it below
  0.1 MPa during tracking);
* ``tracking``: PS3 against the target while the controller is on, the ``fast_fill``
  phase left out (a fill command the pressure is not meant to follow);
* ``fill_overshoot``: the largest ``PS3 - target`` over the ``fill_hold`` phase, the
  overshoot at the end of the fill (the paper's 0.125 MPa);
* per phase of the trajectory, the same errors; and the ticks the controller held.

Pressures in MPa, as the other reports.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from clutch_gateway.dbc.units import PA_PER_MPA
from clutch_gateway.gateway.control.controller import ControlHistory, ControlState
from clutch_gateway.gateway.control.trajectory import FAST_FILL, FILL_HOLD, Trajectory


def _errors(err: NDArray[np.float64]) -> dict[str, float | int | None]:
    err = err[np.isfinite(err)] / PA_PER_MPA
    if err.size == 0:
        return {"rms": None, "max": None, "samples": 0}
    return {
        "rms": float(np.sqrt(np.mean(err**2))),
        "max": float(np.max(np.abs(err))),
        "samples": int(err.size),
    }


def tracking_metrics(
    trajectory: Trajectory,
    history: ControlHistory,
    ps3: Mapping[str, NDArray[np.float64]],
    estimate: Mapping[str, NDArray[np.float64]],
) -> dict[str, Any]:
    """The closed-loop figures of each clutch the trajectory names.

    Parameters
    ----------
    trajectory : Trajectory
        What was tracked (its phases).
    history : ControlHistory
        The controller's steps, one per tick.
    ps3, estimate : mapping
        Clutch -> PS3 and the estimate at the same ticks, Pa (NaN where there is none).

    Raises
    ------
    ValueError
        If the series and the history differ in length.
    """
    out: dict[str, Any] = {}
    for clutch, profile in trajectory.clutches.items():
        h = history.arrays(clutch)
        t, target, state = h["time"], h["target"], h["state"]
        p3, est = np.asarray(ps3[clutch]), np.asarray(estimate[clutch])
        if not len(t) == len(p3) == len(est):
            raise ValueError(
                f"clutch {clutch}: {len(t)} controller steps but {len(p3)} PS3 and "
                f"{len(est)} estimate samples"
            )
        on = np.isfinite(target)
        fill = profile.phases.get(FAST_FILL)
        judged = on & ~((t >= fill[0]) & (t < fill[1])) if fill is not None else on
        phases: dict[str, Any] = {}
        for name, (t0, t1) in profile.phases.items():
            w = on & (t >= t0) & (t < t1)
            phases[name] = {"estimate": _errors((est - p3)[w]), "tracking": _errors((p3 - target)[w])}
        overshoot = None
        hold = profile.phases.get(FILL_HOLD)
        if hold is not None:
            w = on & (t >= hold[0]) & (t < hold[1]) & np.isfinite(p3)
            if w.any():
                overshoot = float(np.max(p3[w] - target[w])) / PA_PER_MPA
        out[clutch] = {
            "estimate": _errors((est - p3)[on]),
            "tracking": _errors((p3 - target)[judged]),
            "fill_overshoot": overshoot,
            "ticks_on": int(on.sum()),
            "ticks_hold": int((state == ControlState.HOLD).sum()),
            "phases": phases,
        }
    return out


def summary_lines(metrics: Mapping[str, Any]) -> list[str]:
    """One line per clutch: estimator error, tracking error, fill overshoot (MPa)."""

    def fmt(x: float | None) -> str:
        return "-" if x is None else f"{x:.4f}"

    lines = []
    for clutch, m in metrics.items():
        e, tr = m["estimate"], m["tracking"]
        lines.append(
            f"clutch {clutch}: estimate vs PS3 RMS {fmt(e['rms'])} max {fmt(e['max'])} MPa (paper < 0.1); "
            f"PS3 vs target RMS {fmt(tr['rms'])} max {fmt(tr['max'])} MPa (fast fill not judged); "
            f"overshoot at the end of the fill {fmt(m['fill_overshoot'])} MPa (paper 0.125); "
            f"{m['ticks_on']} ticks on, {m['ticks_hold']} held"
        )
    return lines
