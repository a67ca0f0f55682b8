"""How good a 1-2 clutch-to-clutch upshift was, from the rig's truth (docs/control.md, section 7).

The figures a transmission engineer judges a shift by, from the rig's true turbine and
output speeds and its drive-shaft torque (the output torque; the rig has no torque
sensor on the bus, so the benchmarks read it from the rig in-process, per tick):

* **speed ratio progress** ``x = (r1 - r) / (r1 - 1)`` of the ratio ``r = w_t / w_out``
  between 1st gear (``r1``, the ratio before the shift, clutch A locked) and 2nd, direct
  (``r = 1``, clutch B locks ring to carrier): 0 in 1st, 1 in 2nd;
* **inertia phase**: from the first tick after the shift command with ``x >= 5 %`` to the
  end of slip, the tick after the last one with ``x < 98 %``; its length is the shift
  duration (None when B never locks);
* **torque dip**: the lowest output torque of the torque phase (from the shift command to
  the start of the inertia phase), as a fraction of the mean over the 0.2 s before the
  command: ``1 - T_min / T_before``;
* **output-torque rate**: the largest ``|dT_out/dt|`` (1 ms differences) from the command
  to 0.2 s after the end of slip, N m/s, the jerk the driveline passes to the car;
* **flare**: the largest turbine overspeed above 1st gear, ``w_t - r1 w_out``, rad/s,
  during the shift (the engine running away when A lets go before B holds).

Pure functions of arrays; nothing here knows a bus or a rig.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

#: Progress that starts the inertia phase and that ends the slip.
INERTIA_START, SLIP_END = 0.05, 0.98
#: Window before the command for the 1st-gear ratio and the torque before the shift, s.
BEFORE = 0.2
#: Time after the end of slip over which the torque rate is judged, s.
AFTER = 0.2


@dataclass(frozen=True)
class ShiftQuality:
    """The figures of one upshift (module docstring); None where the shift did not get there."""

    inertia_start: float | None
    slip_end: float | None
    duration: float | None
    torque_before: float
    torque_dip: float
    torque_rate: float
    flare: float


def shift_quality(
    time: NDArray[np.float64],
    turbine_speed: NDArray[np.float64],
    output_speed: NDArray[np.float64],
    output_torque: NDArray[np.float64],
    command: float,
) -> ShiftQuality:
    """The quality of the upshift commanded at ``command`` (s) in these per-tick series.

    Parameters
    ----------
    time : ndarray
        Tick times, s, increasing and evenly spaced.
    turbine_speed, output_speed : ndarray
        True turbine and output (carrier) speeds, rad/s.
    output_torque : ndarray
        Drive-shaft torque, N m.
    command : float
        Time of the shift command, s.

    Raises
    ------
    ValueError
        If the series differ in length, or do not cover the window before the command
        with the vehicle moving.
    """
    t = np.asarray(time, dtype=np.float64)
    w_t, w_o, torque = (np.asarray(x, dtype=np.float64) for x in (turbine_speed, output_speed, output_torque))
    if not len(t) == len(w_t) == len(w_o) == len(torque):
        raise ValueError(f"series of {len(t)}, {len(w_t)}, {len(w_o)} and {len(torque)} samples")
    before = (t >= command - BEFORE) & (t < command)
    if not before.any() or np.any(w_o[before] <= 0.0):
        raise ValueError(f"the vehicle must move over the {BEFORE:g} s before the command at {command:g} s")
    r1 = float(np.median(w_t[before] / w_o[before]))
    torque_before = float(np.mean(torque[before]))
    after = t >= command
    with np.errstate(divide="ignore", invalid="ignore"):
        progress = (r1 - w_t / w_o) / (r1 - 1.0)
    started = np.flatnonzero(after & (progress >= INERTIA_START))
    inertia_start = float(t[started[0]]) if started.size else None
    slip_end: float | None = None
    if started.size:
        rest = np.arange(started[0], len(t))
        short = rest[progress[rest] < SLIP_END]
        last = int(short[-1]) if short.size else int(started[0]) - 1
        if last + 1 < len(t):
            slip_end = float(t[last + 1])
    torque_phase = after & (t < inertia_start) if inertia_start is not None else after
    dip = 1.0 - float(np.min(torque[torque_phase])) / torque_before if torque_phase.any() else 0.0
    end = (slip_end if slip_end is not None else float(t[-1])) + AFTER
    judged = after & (t <= end)
    rate = np.abs(np.diff(torque[judged])) / np.diff(t[judged]) if judged.sum() > 1 else np.zeros(1)
    flare = float(np.max(w_t[judged] - r1 * w_o[judged])) if judged.any() else 0.0
    return ShiftQuality(
        inertia_start,
        slip_end,
        None if inertia_start is None or slip_end is None else slip_end - inertia_start,
        torque_before,
        dip,
        float(np.max(rate)),
        max(flare, 0.0),
    )
