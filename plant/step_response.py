"""The seed paper's Fig. 11 step experiment on one simulated clutch actuator.

The UKF seed paper (SAGE *Advances in Mechanical Engineering*, 2024, DOI
10.1177/16878132241278409) verifies its model with a current step: 0 -> 0.3 A at 1.00 s,
back to 0 at 2.00 s, pressures PS1 (pilot), PS2 (feedback), PS3 (clutch) and PS4 (PCV
output) recorded. It reports a pilot rise and fall of about 50 ms, an output-pressure
response of about 0.1 s, a clutch pressure that lags the output pressure during the
fill before all three pressures reach line pressure, and release times of about 40 ms
(feedback) and 60 ms (clutch). :func:`simulate_step` reruns that experiment on
:mod:`clutch_gateway.plant.hydraulics` and measures the same characteristics; :func:`plot_step` draws
it. The measures are defined in :class:`StepCharacteristics`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from clutch_gateway.calib.parameters import ParameterSet
from clutch_gateway.plant import hydraulics
from clutch_gateway.plant.errors import OutputError
from clutch_gateway.plant.parameters import default_parameters

#: Times of the step in s: current on, current off, end of record.
STEP_ON = 1.0
STEP_OFF = 2.0
DURATION = 3.0
#: Solenoid current during the on-phase in A.
STEP_CURRENT = 0.3
#: Frame period in s: the emulator's command and sample grid.
FRAME = 1.0e-3
#: Fraction of the change a rise, and the pilot's fall, must complete.
RISE_FRACTION = 0.95
#: Fraction of the drop the feedback and clutch pressures must complete on release.
FALL_FRACTION = 0.90


@dataclass(frozen=True)
class StepCharacteristics:
    """Measured characteristics of the step, all times in s from the current step.

    Attributes
    ----------
    pilot_rise : float
        PS1 (pilot pressure p_p): time after 1.00 s until it first completes 95 % of
        its change from its value at 1.00 s to its value at 2.00 s. For the first-order
        lag of tau = 10 ms this is 3 tau = 30 ms; the seed's "50 ms" is close to its 5 tau.
    pilot_fall : float
        PS1: time after 2.00 s until it first completes 95 % of its drop from its
        value at 2.00 s to its value at 3.00 s.
    output_response : float
        PS4 (output pressure p_o): time after 1.00 s until it first completes 95 % of
        its change over the on-phase (as for ``pilot_rise``).
    clutch_rise : float
        PS3 (clutch pressure p_c): the same 95 % measure.
    feedback_rise : float
        PS2 (feedback pressure p_f): the same 95 % measure.
    fill_time : float
        Time after 1.00 s until the piston first reaches the kiss point x_kiss (end of
        the filling phase).
    max_lag : float
        Largest PS4 - PS3 in Pa over the filling phase (1.00 s to the kiss point).
    feedback_fall : float
        PS2: time after 2.00 s until it first completes 90 % of its drop from its
        value at 2.00 s to its value at 3.00 s.
    clutch_fall : float
        PS3: the same 90 % measure. 90 %, not 95 %: the return spring holds the
        clutch at about 0.1 MPa (9 % of line pressure) while the piston retracts, and a
        deeper threshold would time the retraction, not the pressure decline.
    """

    pilot_rise: float
    pilot_fall: float
    output_response: float
    clutch_rise: float
    feedback_rise: float
    fill_time: float
    max_lag: float
    feedback_fall: float
    clutch_fall: float


@dataclass(frozen=True)
class StepResult:
    """Time series of the step (one sample per frame, at the end of the frame) and its measures.

    Attributes
    ----------
    time : ndarray
        Sample times in s, the initial rest state at 0 included.
    current : ndarray
        Solenoid current in A held over the frame ending at each sample.
    states : ndarray, shape (len(time), 8)
        Model states, columns as :data:`clutch_gateway.plant.hydraulics.STATE_NAMES`.
    pressures : ndarray, shape (len(time), 4)
        PS1, PS2, PS3, PS4 in Pa (noise-free sensor readings).
    characteristics : StepCharacteristics
        The measures of the record.
    """

    time: np.ndarray
    current: np.ndarray
    states: np.ndarray
    pressures: np.ndarray
    characteristics: StepCharacteristics


def _crossing(time: np.ndarray, signal: np.ndarray, start: float, level: float, rising: bool) -> float:
    """Time after ``start`` at which ``signal`` first reaches ``level``, interpolated linearly.

    Returns NaN if it never does, so that a plant that misses a target fails its test
    rather than reporting a misleading number.
    """
    after = np.nonzero(time >= start)[0]
    seg_t, seg_s = time[after], signal[after]
    hit = np.nonzero(seg_s >= level if rising else seg_s <= level)[0]
    if hit.size == 0:
        return float("nan")
    k = int(hit[0])
    if k == 0:
        return float(seg_t[0] - start)
    t0, t1, s0, s1 = seg_t[k - 1], seg_t[k], seg_s[k - 1], seg_s[k]
    return float(t0 + (level - s0) / (s1 - s0) * (t1 - t0) - start)


def _value_at(time: np.ndarray, signal: np.ndarray, t: float) -> float:
    return float(np.interp(t, time, signal))


def _rise(time: np.ndarray, signal: np.ndarray) -> float:
    before, after = _value_at(time, signal, STEP_ON), _value_at(time, signal, STEP_OFF)
    return _crossing(time, signal, STEP_ON, before + RISE_FRACTION * (after - before), rising=True)


def _fall(time: np.ndarray, signal: np.ndarray, fraction: float) -> float:
    before, after = _value_at(time, signal, STEP_OFF), float(signal[-1])
    return _crossing(time, signal, STEP_OFF, before - fraction * (before - after), rising=False)


def measure(time: np.ndarray, states: np.ndarray, kiss_stroke: float) -> StepCharacteristics:
    """Measure the step characteristics of a record of the Fig. 11 experiment.

    Parameters
    ----------
    time : ndarray
        Sample times in s, covering 0 to 3 s.
    states : ndarray, shape (len(time), 8)
        Model states at those times.
    kiss_stroke : float
        Piston stroke x_kiss in m at which the filling phase ends.

    Returns
    -------
    StepCharacteristics
        Times in s, ``max_lag`` in Pa; NaN for a threshold that is never reached.
    """
    ps1, ps2, ps3, ps4 = states[:, 0], states[:, 4], states[:, 7], states[:, 3]
    fill_time = _crossing(time, states[:, 5], STEP_ON, kiss_stroke, rising=True)
    in_fill = (time >= STEP_ON) & (time <= STEP_ON + (fill_time if np.isfinite(fill_time) else 0.0))
    return StepCharacteristics(
        pilot_rise=_rise(time, ps1),
        pilot_fall=_fall(time, ps1, RISE_FRACTION),
        output_response=_rise(time, ps4),
        clutch_rise=_rise(time, ps3),
        feedback_rise=_rise(time, ps2),
        fill_time=fill_time,
        max_lag=float(np.max(ps4[in_fill] - ps3[in_fill])) if in_fill.any() else float("nan"),
        feedback_fall=_fall(time, ps2, FALL_FRACTION),
        clutch_fall=_fall(time, ps3, FALL_FRACTION),
    )


def simulate_step(params: ParameterSet | None = None, step: float = hydraulics.DEFAULT_STEP) -> StepResult:
    """Simulate the seed's Fig. 11 step on one clutch, noise-free, and measure it.

    The current is 0 A, then 0.3 A from 1.00 s, then 0 A from 2.00 s to 3.00 s. The model
    is advanced frame by frame (1 ms, ``round(FRAME/step)`` ROS2 steps each) from its
    rest state, as the emulator does.

    Parameters
    ----------
    params : ParameterSet, optional
        Hydraulic parameters; the shipped ``hydraulics`` file by default.
    step : float
        Integration step in s; must divide the 1 ms frame.

    Returns
    -------
    StepResult
        Frame-rate time series and their characteristics.
    """
    ps = default_parameters("hydraulics") if params is None else params
    p = hydraulics.pack(ps)
    substeps = round(FRAME / step)
    if substeps < 1 or abs(substeps * step - FRAME) > 1e-12:
        raise ValueError(f"step {step!r} s does not divide the {FRAME} s frame")
    frames = round(DURATION / FRAME)
    time = np.arange(frames + 1) * FRAME
    current = np.where((time > STEP_ON + 1e-9) & (time <= STEP_OFF + 1e-9), STEP_CURRENT, 0.0)
    states = np.empty((frames + 1, len(hydraulics.STATE_NAMES)))
    x = hydraulics.initial_state(p)
    states[0] = x
    for k in range(1, frames + 1):
        x = hydraulics.advance(x, float(current[k]), p, step, substeps)
        states[k] = x
    pressures = np.array([hydraulics.sensor_pressures(s) for s in states])
    return StepResult(
        time=time,
        current=current,
        states=states,
        pressures=pressures,
        characteristics=measure(time, states, ps.scalar("kiss_stroke")),
    )


def plot_step(path: str | Path, params: ParameterSet | None = None) -> StepCharacteristics:
    """Simulate the Fig. 11 step and write a PNG of PS1-PS4 with the measures annotated.

    Parameters
    ----------
    path : str or Path
        Output PNG file.
    params : ParameterSet, optional
        Hydraulic parameters; the shipped file by default.

    Returns
    -------
    StepCharacteristics
        The measures drawn on the figure.

    Raises
    ------
    OutputError
        If the file cannot be written.
    """
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    res = simulate_step(params)
    c = res.characteristics
    fig, ax = plt.subplots(figsize=(9.0, 5.0), constrained_layout=True)
    labels = ("PS1 pilot", "PS2 feedback", "PS3 clutch", "PS4 output")
    for j, label in enumerate(labels):
        ax.plot(res.time, res.pressures[:, j] / 1e6, label=label)
    ax.set_xlim(0.9, DURATION)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("pressure [MPa]")
    ax.set_title("Fig. 11 step: 0 -> 0.3 A at 1.00 s, 0 A at 2.00 s (seed paper, simulated)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right")
    text = "\n".join(
        (
            f"PS1 rise / fall (95 %): {c.pilot_rise * 1e3:.0f} / {c.pilot_fall * 1e3:.0f} ms",
            f"PS4 response (95 %): {c.output_response * 1e3:.0f} ms",
            f"PS3 rise (95 %): {c.clutch_rise * 1e3:.0f} ms, fill {c.fill_time * 1e3:.0f} ms",
            f"max(PS4 - PS3) in fill: {c.max_lag / 1e6:.2f} MPa",
            f"PS2 / PS3 fall (90 %): {c.feedback_fall * 1e3:.0f} / {c.clutch_fall * 1e3:.0f} ms",
        )
    )
    ax.text(
        0.99,
        0.45,
        text,
        transform=ax.transAxes,
        ha="right",
        va="top",
        family="monospace",
        fontsize=8,
        bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "0.7"},
    )
    try:
        fig.savefig(Path(path), dpi=120)
    except OSError as err:
        raise OutputError(f"cannot write step plot {path}: {err}") from err
    finally:
        plt.close(fig)
    return c
