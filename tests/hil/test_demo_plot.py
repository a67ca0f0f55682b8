"""The demo's plot reads at a glance: what ran, every trace and shading named, phases, the judged error.

One demo of the ``step`` scenario on an injected clock (no tick skipped, the same run on
any machine) past the start of its fill (``[phases]`` fill_a from 1.0 s), and the
figure its plot is drawn from.
"""

from __future__ import annotations

from collections.abc import Iterator

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.figure import Figure

from clutch_gateway.gateway.report import replay_figure
from clutch_gateway.hil.demo import Demo, DemoResult, DemoSettings
from clutch_gateway.plant.scenario import load_scenario

from .fake_time import FakeTime

SETTINGS = DemoSettings(duration=1.3, scenario="step", seed=3)


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> tuple[Demo, DemoResult]:
    from dataclasses import replace

    fake = FakeTime()
    run = Demo(replace(SETTINGS, out_dir=tmp_path_factory.mktemp("plot")))
    return run, run.finish(run.run_live(clock=fake.clock, sleep=fake.sleep))


@pytest.fixture
def figure(demo: tuple[Demo, DemoResult]) -> Iterator[Figure]:
    run, result = demo
    fig = replay_figure(result.replayed, title=run.title(0.0), phases=load_scenario("step").phases)
    fig.canvas.draw()
    yield fig
    plt.close(fig)


def test_the_plot_is_written(demo: tuple[Demo, DemoResult]) -> None:
    assert demo[1].plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_title_names_scenario_seed_mismatch_and_estimators(figure: Figure) -> None:
    title = figure.get_suptitle()
    for part in ("scenario step", "seed 3", "mismatch 0.05", "estimators A=ukf, B=ukf", "skipped 0.0 %"):
        assert part in title, title


def test_every_trace_and_shading_is_in_a_legend_that_covers_no_panel(figure: Figure) -> None:
    panels = figure.axes[:4]
    legends = [leg for ax in panels if (leg := ax.get_legend()) is not None]
    assert len(legends) == 2, "one legend per clutch"
    for legend in legends:
        labels = {t.get_text() for t in legend.get_texts()}
        assert {
            "PS3 clutch (rig truth)",
            "PS4 valve output",
            "estimate (ukf)",
            "estimate ±2 std",
            "estimate - PS3",
            "settling 0.2 s, not judged",
            "status not ok (init, degraded, invalid)",
            "phase fill_a 1-1.1 s",
            "phase engaged_a 1.1-2 s",
        } <= labels, labels
        # release_a (2-3 s) is after the end of the run: not drawn, not named.
        assert not any("release_a" in label for label in labels)
        box = legend.get_window_extent()
        for ax in panels:
            assert not box.overlaps(ax.get_window_extent()), "a legend over a panel hides its traces"


def test_phases_are_named_on_the_pressure_panels(figure: Figure) -> None:
    for top in figure.axes[:2]:
        names = {t.get_text() for t in top.texts}
        assert {"fill_a", "engaged_a"} <= names, names


def test_the_error_axis_shows_the_judged_error_not_the_start_up_transient(
    demo: tuple[Demo, DemoResult], figure: Figure
) -> None:
    replayed = demo[1].replayed
    bottoms = figure.axes[2:4]
    for clutch, ax in zip(replayed.series, bottoms, strict=True):
        s = replayed.series[clutch]
        error = np.abs(s.pressure - s.ps3) / 1e6
        after = (s.time >= replayed.start + replayed.config.settle) & np.isfinite(error)
        judged, transient = float(np.max(error[after])), float(np.nanmax(error[~after]))
        low, high = ax.get_ylim()
        assert -low >= judged and high >= judged
        # This run's start-up error is larger than anything after it: the test can fail.
        assert transient > max(-low, high), (clutch, transient, (low, high))
