"""Accuracy report of a replay: each clutch's estimate against the rig's PS3.

PS3 (the clutch-chamber transducer) is rig instrumentation that a production TCU does not
have; the replay decodes it from the log only to judge the estimate, never to feed it.
The error is ``estimate - PS3`` at the gateway's ticks where both exist. Ticks within
the settling window after the start of the log are left out: every estimator starts
from an unknown state, and the figure of merit is how it tracks, not how it starts
(the default window, 0.2 s, is the issue's "after 0.2 s").

For context the report also gives the naive guess "clutch pressure = PS4" on the same
ticks, and, when phases are given (the ``[phases]`` table of a scenario file, in log
time), the same figures per phase.

What the estimate claimed is reported next to how good it was: the ticks per status and
per source (a UKF that falls back to its model sends source ``model``), the error on
the ticks that went out ``ok`` alone, and the estimator's own counts (gated samples,
NIS alarms, re-initialisations, clamps, covariance repairs).
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from clutch_gateway.gateway.errors import GatewayError
from clutch_gateway.gateway.estimators.base import EstimatorStats, Source, Status
from clutch_gateway.gateway.inputs import RIG_INPUTS
from clutch_gateway.gateway.replay import ClutchSeries, ReplayResult

if TYPE_CHECKING:
    from matplotlib.figure import Figure

MPA = 1.0e6


@dataclass(frozen=True)
class ErrorStats:
    """Error of a pressure series against PS3, in MPa."""

    samples: int
    rms: float
    max: float
    mean_abs: float

    @classmethod
    def of(cls, error: NDArray[np.float64]) -> ErrorStats:
        """Statistics of ``error`` (Pa, NaN where there is no pair)."""
        e = error[np.isfinite(error)] / MPA
        if e.size == 0:
            return cls(0, math.nan, math.nan, math.nan)
        return cls(
            int(e.size), float(np.sqrt(np.mean(e**2))), float(np.max(np.abs(e))), float(np.mean(np.abs(e)))
        )


@dataclass(frozen=True)
class ClutchReport:
    """Accuracy of one clutch's estimate, overall and per phase, and what it claimed.

    ``ok_estimate`` is the error on the ticks after the settling window whose status was
    ``ok``; ``statuses`` and ``sources`` count every tick by status and source name;
    ``stats`` is the estimator's own counts (None when the replay did not keep them).
    """

    clutch: str
    estimator: str
    coverage: float
    estimate: ErrorStats
    naive_ps4: ErrorStats
    phases: Mapping[str, tuple[ErrorStats, ErrorStats]]
    ok_estimate: ErrorStats
    statuses: Mapping[str, int]
    sources: Mapping[str, int]
    stats: EstimatorStats | None = None


def read_phases(path: Path) -> dict[str, tuple[float, float]]:
    """The ``[phases]`` table of a TOML file (a scenario file), name -> (t0, t1) in s.

    Raises
    ------
    GatewayError
        If the file cannot be read or has no well-formed ``[phases]`` table.
    """
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise GatewayError(f"cannot read phases from {path}: {err}") from err
    table = doc.get("phases")
    if not isinstance(table, dict) or not table:
        raise GatewayError(f"{path}: no [phases] table")
    out: dict[str, tuple[float, float]] = {}
    for name, window in table.items():
        if (
            not isinstance(window, list)
            or len(window) != 2
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in window)
            or not window[0] < window[1]
        ):
            raise GatewayError(f"{path}: [phases] {name} must be [t0, t1] with t0 < t1")
        out[name] = (float(window[0]), float(window[1]))
    return out


def clutch_report(
    series: ClutchSeries,
    clutch: str,
    estimator: str,
    *,
    start: float,
    settle: float,
    phases: Mapping[str, tuple[float, float]] | None = None,
    stats: EstimatorStats | None = None,
) -> ClutchReport:
    """Accuracy of one clutch's series after ``start + settle`` (log time, s)."""
    after = series.time >= start + settle
    error = np.where(after, series.pressure - series.ps3, np.nan)
    naive = np.where(after, series.ps4 - series.ps3, np.nan)
    coverage = float(np.mean(np.isfinite(series.pressure[after]))) if np.any(after) else 0.0
    per_phase = {}
    for name, (t0, t1) in (phases or {}).items():
        inside = (series.time >= t0) & (series.time < t1)
        per_phase[name] = (
            ErrorStats.of(np.where(inside, error, np.nan)),
            ErrorStats.of(np.where(inside, naive, np.nan)),
        )
    ok = ErrorStats.of(np.where(series.status == Status.OK, error, np.nan))
    statuses = {s.name.lower(): int(np.count_nonzero(series.status == s)) for s in Status}
    sources = {s.name.lower(): int(np.count_nonzero(series.source == s)) for s in Source}
    return ClutchReport(
        clutch,
        estimator,
        coverage,
        ErrorStats.of(error),
        ErrorStats.of(naive),
        per_phase,
        ok,
        statuses,
        {k: v for k, v in sources.items() if v},
        stats,
    )


def replay_report(
    result: ReplayResult, phases: Mapping[str, tuple[float, float]] | None = None
) -> list[ClutchReport]:
    """One :class:`ClutchReport` per clutch of a replay, with its configured settling window."""
    return [
        clutch_report(
            series,
            clutch,
            result.config.estimators[clutch],
            start=result.start,
            settle=result.config.settle,
            phases=phases,
            stats=result.counts.clutches.get(clutch),
        )
        for clutch, series in result.series.items()
    ]


def replay_warnings(result: ReplayResult) -> list[str]:
    """What a replay's figures cannot show: no rig frames at all, or a clutch with no error to give."""
    if result.rig_frames == 0:
        return [
            f"{result.path} holds {result.frames_in} frames but none of the rig's "
            f"({', '.join(RIG_INPUTS)}): nothing to estimate from, no PS3 to judge against"
        ]
    return [
        f"clutch {rep.clutch}: no tick after the {result.config.settle:g} s settling window has both "
        f"an estimate and PS3, so its errors are empty"
        for rep in replay_report(result)
        if rep.estimate.samples == 0
    ]


def report_document(
    results: Mapping[str, ReplayResult], phases: Mapping[str, tuple[float, float]] | None = None
) -> dict[str, Any]:
    """The JSON document of ``clutch-gateway replay --report``.

    ``results`` maps a label (the estimator choice of each replay pass) to its result;
    the first is the replay whose frames were written.
    """
    first = next(iter(results.values()))
    doc: dict[str, Any] = {
        "log": str(first.path),
        "settle_s": first.config.settle,
        "units": "MPa",
        "error": "estimate - PS3 at the gateway's ticks",
        "phases": {k: list(v) for k, v in (phases or {}).items()},
        "runs": {},
    }
    for label, result in results.items():
        clutches = {}
        for rep in replay_report(result, phases):
            clutches[rep.clutch] = {
                "estimator": rep.estimator,
                "coverage": rep.coverage,
                "estimate": asdict(rep.estimate),
                "naive_ps4": asdict(rep.naive_ps4),
                "ok_estimate": asdict(rep.ok_estimate),
                "ticks_by_status": dict(rep.statuses),
                "ticks_by_source": dict(rep.sources),
                "estimator_counts": asdict(rep.stats) if rep.stats is not None else None,
                "phases": {
                    k: {"estimate": asdict(e), "naive_ps4": asdict(n)} for k, (e, n) in rep.phases.items()
                },
            }
        doc["runs"][label] = {
            "warnings": replay_warnings(result),
            "speed_factor": result.speed_factor,
            "counts": asdict(result.counts),
            "clutches": clutches,
        }
    return doc


def write_report(path: Path, doc: Mapping[str, Any]) -> None:
    """Write ``doc`` as JSON (NaN written as null)."""

    def clean(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [clean(x) for x in v]
        return v

    try:
        path.write_text(json.dumps(clean(doc), indent=2) + "\n", encoding="utf-8")
    except OSError as err:
        raise GatewayError(f"cannot write report {path}: {err}") from err


def plot_replay(
    path: Path,
    result: ReplayResult,
    *,
    title: str | None = None,
    phases: Mapping[str, tuple[float, float]] | None = None,
) -> None:
    """Write :func:`replay_figure` of ``result`` as a PNG.

    Raises
    ------
    GatewayError
        If the file cannot be written.
    """
    save_figure(replay_figure(result, title=title, phases=phases), path)


def save_figure(fig: Figure, path: Path) -> None:
    """Write ``fig`` to ``path`` (its format from the suffix) and close it.

    Raises
    ------
    GatewayError
        If the file cannot be written.
    """
    import matplotlib.pyplot as plt

    try:
        fig.savefig(path, dpi=110)
    except OSError as err:
        raise GatewayError(f"cannot write plot {path}: {err}") from err
    finally:
        plt.close(fig)


def replay_figure(
    result: ReplayResult,
    *,
    title: str | None = None,
    phases: Mapping[str, tuple[float, float]] | None = None,
) -> Figure:
    """PS3 (truth), PS4 and the estimate with its ±2 std band, per clutch (MPa on log time).

    Under each clutch's pressures, its error (estimate - PS3, MPa) on an axis scaled to
    the ticks after the settling window, the ticks judged by the report: the start-up
    transient, shaded grey, runs off it. Shaded orange: the ticks whose estimate went out
    with a status other than ``ok``. ``phases`` (log time, s), the ``[phases]`` table of
    a scenario, are shaded and named in both panels where they overlap the log. The title
    is ``title`` (default: the log and the estimators); each column's legend sits under
    its panels, covering no trace. The caller closes the figure (``pyplot.close``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    clutches = list(result.series)
    chosen = ", ".join(f"{c}={e}" for c, e in result.config.estimators.items())
    # Phase colours clear of the orange (status) and grey (settling) shading.
    phase_colors = ("tab:green", "tab:blue", "tab:purple", "tab:cyan", "tab:olive")
    fig, axes = plt.subplots(
        2,
        len(clutches),
        figsize=(7 * len(clutches), 8),
        sharex=True,
        squeeze=False,
        gridspec_kw={"height_ratios": [3, 1.3]},
    )
    for col, clutch in enumerate(clutches):
        s = result.series[clutch]
        top, bottom = axes[0][col], axes[1][col]
        phase_handles = []
        for i, (name, (start, end)) in enumerate((phases or {}).items()):
            # A phase beyond the log would stretch the time axis over nothing.
            t0, t1 = max(start, result.start), min(end, result.end)
            if t0 >= t1:
                continue
            color = phase_colors[i % len(phase_colors)]
            for ax in (top, bottom):
                ax.axvspan(t0, t1, color=color, alpha=0.12, lw=0, zorder=0)
                ax.axvline(t0, color="0.5", lw=0.6, ls=":", zorder=0)
            top.text(
                (t0 + t1) / 2, 0.99, name, transform=top.get_xaxis_transform(), rotation=90,
                ha="center", va="top", fontsize=7, color="0.3",
            )
            phase_handles.append(Patch(color=color, alpha=0.12, label=f"phase {name} {start:g}-{end:g} s"))
        top.plot(s.time, s.ps3 / MPA, color="k", lw=1.6, label="PS3 clutch (rig truth)")
        top.plot(s.time, s.ps4 / MPA, color="tab:red", lw=0.8, alpha=0.8, label="PS4 valve output")
        top.plot(
            s.time,
            s.pressure / MPA,
            color="tab:blue",
            lw=1.0,
            label=f"estimate ({result.config.estimators[clutch]})",
        )
        top.fill_between(
            s.time,
            (s.pressure - 2 * s.std) / MPA,
            (s.pressure + 2 * s.std) / MPA,
            color="tab:blue",
            alpha=0.2,
            lw=0,
            label="estimate ±2 std",
        )
        peak = np.nanmax(np.concatenate([s.ps3, s.ps4, [0.0]])) / MPA
        top.set_ylim(-0.1, 1.1 * peak + 0.05)
        top.set_title(f"clutch {clutch}")
        top.set_ylabel("pressure [MPa]")
        top.grid(alpha=0.3)
        error = (s.pressure - s.ps3) / MPA
        bottom.plot(s.time, error, color="tab:blue", lw=0.8, label="estimate - PS3")
        bottom.axvspan(
            result.start,
            result.start + result.config.settle,
            color="0.6",
            alpha=0.5,
            lw=0,
            label=f"settling {result.config.settle:g} s, not judged",
        )
        bottom.fill_between(
            s.time,
            0,
            1,
            where=s.status != Status.OK,
            transform=bottom.get_xaxis_transform(),
            color="tab:orange",
            alpha=0.25,
            lw=0,
            label="status not ok (init, degraded, invalid)",
        )
        judged = error[(s.time >= result.start + result.config.settle) & np.isfinite(error)]
        if judged.size:
            reach = max(float(np.max(np.abs(judged))), 1e-3)
            bottom.set_ylim(-1.15 * reach, 1.15 * reach)
        bottom.set_ylabel("estimate - PS3 [MPa]")
        bottom.set_xlabel("log time [s]")
        bottom.grid(alpha=0.3)
        handles = [*top.get_legend_handles_labels()[0], *bottom.get_legend_handles_labels()[0]]
        bottom.legend(
            handles=handles + phase_handles,
            loc="upper center",
            bbox_to_anchor=(0.5, -0.32),
            ncol=2,
            fontsize=8,
            frameon=False,
        )
    fig.suptitle(title if title is not None else f"replay of {result.path.name}: estimators {chosen}")
    fig.tight_layout()
    return fig
