"""The 1-2 upshift's torque, inertia and locked phases of one recorded log, from its speeds.

A scenario's ``[phases]`` are fixed times, set on the ideal rig at the nominal condition.
Where the rig's valves lag (the default rig) or the vehicle is heavier and climbing (the
ISS paper's off-nominal condition) the shift's phases move by tens of milliseconds, and a
fixed inertia window then holds part of the torque phase and part of the locked clutch,
where every speed-based observer runs its valve model. So the accuracy table measures the
shift's phases where they happened in each log, from the rig's own speed frames
(``RIG_Speeds``, 100 Hz), with the definitions of ``docs/calibration.md``:

- the inertia phase starts at the first frame after the fill starts whose turbine/output
  ratio is more than ``RATIO_TOLERANCE`` below the first-gear ratio (measured in the same
  log over the ``BEFORE`` seconds before the fill);
- it ends, and the locked phase starts, at the first frame after that whose slip of
  clutch B (turbine minus output speed) is below ``LOCK_SLIP``;
- the torque phase runs from the scenario's torque start to the inertia phase; fill and
  the end of the locked phase stay the scenario's.

These are measurements of the rig's signals for the report, never inputs to an estimator.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

#: Relative fall of turbine/output below the first-gear ratio that starts the inertia phase.
RATIO_TOLERANCE = 0.01
#: Slip of clutch B below which it has locked, rad/s (the speed noise is 0.07 rad/s).
LOCK_SLIP = 1.0
#: Seconds before the fill over which the first-gear ratio is measured.
BEFORE = 0.2
_RPM = 2.0 * math.pi / 60.0


def speeds(log: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time from the first frame (s), turbine and output speed (rad/s) of the log's speed frames."""
    import can

    from clutch_gateway.dbc import load_database

    message = load_database().get_message_by_name("RIG_Speeds")
    t0: float | None = None
    rows: list[tuple[float, float, float]] = []
    with can.LogReader(str(log)) as reader:
        for frame in reader:
            if t0 is None:
                t0 = frame.timestamp
            if frame.arbitration_id == message.frame_id and not frame.is_error_frame:
                d = message.decode(frame.data, decode_choices=False)
                rows.append((frame.timestamp - t0, float(d["TurbineSpeed"]) * _RPM,
                             float(d["OutputSpeed"]) * _RPM))
    a = np.array(rows, dtype=np.float64).reshape(-1, 3)
    return a[:, 0], a[:, 1], a[:, 2]


def shift_phase_windows(log: Path,
                        phases: Mapping[str, tuple[float, float]]) -> dict[str, tuple[float, float]]:
    """``phases`` with ``torque``, ``inertia`` and ``locked`` moved to where the log's shift had them.

    ``phases`` must hold ``fill_b``, ``torque``, ``inertia`` and ``locked`` (the shift
    scenarios' windows). Where the log shows no inertia phase or no lock-up (a shift that
    did not happen) the scenario's windows are returned unchanged.
    """
    t, w_t, w_c = speeds(log)
    fill = phases["fill_b"][0]
    before = (t >= fill - BEFORE) & (t < fill) & (w_c > 1.0)
    if not before.any():
        return dict(phases)
    first_gear = float(np.median(w_t[before] / w_c[before]))
    after = t >= fill
    ratio = np.where(w_c > 1.0, w_t / np.maximum(w_c, 1.0), first_gear)
    slipping = np.nonzero(after & (ratio < first_gear * (1.0 - RATIO_TOLERANCE)))[0]
    if slipping.size == 0:
        return dict(phases)
    start = float(t[slipping[0]])
    locked = np.nonzero((t > start) & (np.abs(w_t - w_c) < LOCK_SLIP))[0]
    if locked.size == 0:
        return dict(phases)
    end = float(t[locked[0]])
    out = dict(phases)
    out["torque"] = (phases["torque"][0], start)
    out["inertia"] = (start, end)
    out["locked"] = (end, max(phases["locked"][1], end))
    return out
