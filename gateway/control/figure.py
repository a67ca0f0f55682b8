"""The tracking figure of a closed-loop run, as the UKF paper's Fig. 12.

Per clutch of the trajectory, the engaging and the disengaging phase side by side: the
target, the rig's clutch pressure PS3 (the truth the TCU does not have) and the estimate
the controller acted on, with its 2-std band, in MPa on the controller's time. The title
of each panel gives what :func:`~clutch_gateway.gateway.control.metrics.tracking_metrics`
measured there.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

from clutch_gateway.dbc.units import PA_PER_MPA
from clutch_gateway.gateway.control.controller import ControlHistory
from clutch_gateway.gateway.control.trajectory import FAST_FILL, Profile, Trajectory

if TYPE_CHECKING:
    from matplotlib.figure import Figure

#: Phases that bound the engaging and the disengaging panel (engage-disengage's names).
HOLD, DISENGAGE = "hold", "disengage"
#: Time shown before the fill and after the release, s.
MARGIN = 0.05


class Series(Protocol):
    """A clutch's per-tick series, at the controller's steps (a replay's ``ClutchSeries``)."""

    @property
    def ps3(self) -> NDArray[np.float64]:
        """PS3, Pa."""

    @property
    def pressure(self) -> NDArray[np.float64]:
        """The estimate, Pa (NaN where none)."""

    @property
    def std(self) -> NDArray[np.float64]:
        """Its standard deviation, Pa."""


def windows(profile: Profile) -> dict[str, tuple[float, float]]:
    """The panels of one clutch: ``engaging`` and ``disengaging`` windows (s) from its phases.

    Engaging: from just before the fast fill to the start of the hold; disengaging: from the
    last tenth of the hold to just after the release. A profile without those phases is
    shown whole, in one panel.
    """
    ph = profile.phases
    if FAST_FILL in ph and HOLD in ph and DISENGAGE in ph:
        hold0, hold1 = ph[HOLD]
        return {
            "engaging": (max(0.0, ph[FAST_FILL][0] - MARGIN), hold0 + 0.1 * (hold1 - hold0)),
            "disengaging": (hold1 - 0.1 * (hold1 - hold0), min(profile.end, ph[DISENGAGE][1] + 2 * MARGIN)),
        }
    return {"whole": (0.0, profile.end)}


def _caption(m: Mapping[str, Any]) -> str:
    def fmt(x: float | None) -> str:
        return "-" if x is None else f"{x:.3f}"

    e, tr = m["estimate"], m["tracking"]
    return (
        f"estimate - PS3 max {fmt(e['max'])} (RMS {fmt(e['rms'])}), PS3 - target max {fmt(tr['max'])} "
        f"(RMS {fmt(tr['rms'])}), fill overshoot {fmt(m['fill_overshoot'])} MPa"
    )


def tracking_figure(
    trajectory: Trajectory,
    history: ControlHistory,
    series: Mapping[str, Series],
    metrics: Mapping[str, Any],
    *,
    title: str,
) -> Figure:
    """Target, PS3 and the estimate with its ±2 std band per clutch and phase (MPa).

    Parameters
    ----------
    trajectory : Trajectory
        What was tracked.
    history : ControlHistory
        The controller's steps (their times are the x axis, s).
    series : mapping
        Clutch -> PS3, estimate and its std at the same steps, Pa.
    metrics : mapping
        Clutch -> :func:`~clutch_gateway.gateway.control.metrics.tracking_metrics` figures.
    title : str
        The figure's title.

    The caller closes the figure (``pyplot.close``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    clutches = list(trajectory.clutches)
    panels = {c: windows(trajectory.clutches[c]) for c in clutches}
    cols = max(len(p) for p in panels.values())
    fig, axes = plt.subplots(
        len(clutches), cols, figsize=(6.5 * cols, 3.8 * len(clutches)), squeeze=False, constrained_layout=True
    )
    for row, clutch in enumerate(clutches):
        h = history.arrays(clutch)
        t, target = h["time"] - h["time"][0], h["target"]
        s = series[clutch]
        p3, est, std = (np.asarray(x) / PA_PER_MPA for x in (s.ps3, s.pressure, s.std))
        for col, (name, (t0, t1)) in enumerate(panels[clutch].items()):
            ax = axes[row][col]
            w = (t >= t0) & (t <= t1)
            ax.fill_between(t[w], (est - 2 * std)[w], (est + 2 * std)[w], color="tab:blue", alpha=0.25,
                            lw=0, label="estimate ±2 std")
            ax.plot(t[w], (target / PA_PER_MPA)[w], "k--", lw=1.2, label="target")
            ax.plot(t[w], p3[w], color="tab:red", lw=1.2, label="PS3 (rig)")
            ax.plot(t[w], est[w], color="tab:blue", lw=1.0, label="estimate")
            caption = f"\n{_caption(metrics[clutch])}" if col == 0 else ""
            ax.set_title(f"clutch {clutch}, {name}{caption}", fontsize=9)
            ax.set_xlabel("time [s]")
            ax.set_ylabel("clutch pressure [MPa]")
            ax.grid(True, alpha=0.3)
            ax.legend(loc="best", fontsize=8)
        for col in range(len(panels[clutch]), cols):
            axes[row][col].set_visible(False)
    fig.suptitle(title, fontsize=10)
    return fig


def plot_tracking(
    path: Path,
    trajectory: Trajectory,
    history: ControlHistory,
    series: Mapping[str, Series],
    metrics: Mapping[str, Any],
    *,
    title: str,
) -> None:
    """Write :func:`tracking_figure` to ``path`` (its format from the suffix).

    Raises
    ------
    GatewayError
        If the file cannot be written.
    """
    from clutch_gateway.gateway.report import save_figure

    save_figure(tracking_figure(trajectory, history, series, metrics, title=title), path)
