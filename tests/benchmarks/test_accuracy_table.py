"""``benchmarks/accuracy_table.py``: one replay per log gives what a replay per configuration gives."""

from __future__ import annotations

from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from clutch_gateway.gateway.replay import replay
from clutch_gateway.plant.recorder import record_scenario

from .conftest import load_benchmark

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def accuracy_table() -> ModuleType:
    return load_benchmark("accuracy_table")


def test_one_replay_of_every_configuration_equals_a_replay_of_each(accuracy_table: ModuleType,
                                                                  tmp_path: Path) -> None:
    # The upshift, off-nominal, at 5 % mismatch: every estimator acts (the speed-based ones in
    # the torque and inertia phases), at 1 kHz and at 100 Hz, on both clutches.
    log = tmp_path / "shift.log"
    record_scenario("shift-1-2", log, seed=3, mismatch=0.05, condition="off-nominal")
    configs = accuracy_table.run_configs(tmp_path)
    bundled = accuracy_table.replay_all(log, configs)
    compared = 0
    for label, config in configs.items():
        alone = replay(log, config=config)
        for clutch in accuracy_table.RUNS[label][2]:
            s = alone.series[clutch]
            time_s, ps3, pressure, std, status = bundled[label][clutch]
            assert np.array_equal(time_s, s.time) and np.array_equal(ps3, s.ps3, equal_nan=True)
            assert np.array_equal(pressure, s.pressure, equal_nan=True), (label, clutch)
            assert np.array_equal(std, s.std, equal_nan=True), (label, clutch)
            assert np.array_equal(status, s.status), (label, clutch)
            assert np.count_nonzero(np.isfinite(pressure)) > 0.9 * pressure.size, (label, clutch)
            compared += 1
    assert compared == sum(len(clutches) for _, _, clutches in accuracy_table.RUNS.values())


def test_an_estimate_marked_init_is_not_judged(accuracy_table: ModuleType) -> None:
    # A TCU does not use an estimate its frame marks init: a 0.3 MPa error on such a tick is
    # in no figure, while the same error on an ok or degraded tick is the window's peak.
    from clutch_gateway.gateway.estimators.base import Status

    t = np.arange(0, 3001) * 1e-3
    truth = np.full(t.size, 0.5e6)
    estimate = truth + 0.01e6
    std = np.full(t.size, 0.02e6)
    job = accuracy_table.Job("step", "default", "nominal", 0.05, 0)
    for status, peak in ((Status.INIT, 0.01), (Status.OK, 0.3), (Status.DEGRADED, 0.3)):
        codes = np.full(t.size, int(Status.OK), dtype=np.int8)
        codes[1050] = int(status)
        wrong = estimate.copy()
        wrong[1050] = truth[1050] + 0.3e6
        series = {"ukf": {"A": (t, truth, wrong, std, codes)}}
        rows = [r for r in accuracy_table.job_rows(job, series) if r["phase"] == "fill_a"]
        assert len(rows) == 1 and rows[0]["peak"] == pytest.approx(peak), status
        in_fill = int(np.count_nonzero((t >= 1.0) & (t < 1.1)))
        assert rows[0]["ticks"] == in_fill - (status is Status.INIT)


def test_the_oil_bands_are_the_scenarios_own_oil_temperature(accuracy_table: ModuleType) -> None:
    t = np.arange(0, 60001) * 1e-3  # warm-up: 60 s, 30 -> 90 degC linear in the scenario file
    oil = accuracy_table.oil_temperature_c("warm-up", t)
    assert oil[0] == pytest.approx(30.0) and oil[30000] == pytest.approx(60.0, abs=0.01)
    assert oil[-1] == pytest.approx(90.0)
    windows = {w.name: w for w in accuracy_table.windows("warm-up", t)}
    bands = [w for w in windows.values() if w.kind == "oil band"]
    assert [w.name for w in bands] == ["oil 30-50 °C", "oil 50-70 °C", "oil 70-90 °C"]
    # Each band a third of the run, together every tick once.
    assert [int(np.count_nonzero(w.mask)) for w in bands] == pytest.approx([20000, 20000, 20001], abs=2)
    assert np.array_equal(sum(w.mask.astype(int) for w in bands), np.ones_like(t, dtype=int))
    assert windows["cold"].oil_c == "30-40" and windows["hot"].oil_c == "80-90"


def test_a_scenario_without_an_oil_input_runs_at_the_reference_and_has_no_bands(
        accuracy_table: ModuleType) -> None:
    t = np.arange(0, 3001) * 1e-3
    windows = accuracy_table.windows("step", t)
    assert windows and all(w.kind == "phase" and w.oil_c == "40" for w in windows)


def test_the_upshifts_phases_are_measured_from_the_rigs_speeds(accuracy_table: ModuleType,
                                                                tmp_path: Path) -> None:
    from clutch_gateway.plant.scenario import load_scenario

    phases = dict(load_scenario("shift-1-2").phases)
    measured = {}
    for condition in ("nominal", "off-nominal"):
        log = tmp_path / f"{condition}.log"
        record_scenario("shift-1-2", log, seed=0, mismatch=0.05, condition=condition)
        t, turbine, output = accuracy_table.log_speeds(log)
        got = accuracy_table.measured_shift(phases, (t, turbine, output))
        start, end = got["inertia (speeds)"]
        assert got["torque (speeds)"] == (phases["torque"][0], start)
        ratio = turbine / np.maximum(output, 1.0)
        first, second = np.median(ratio[(t >= 7.5) & (t < 7.7)]), np.median(ratio[t >= t[-1] - 0.5])
        # Before the start the ratio has not left 1st gear's towards 2nd's (a flare of the turbine
        # as A lets go raises it); at the end it has all but reached 2nd's.
        assert np.all(first - ratio[(t >= 7.7) & (t < start)] <= 0.02 * (first - second))
        assert first - ratio[t == start][0] > 0.02 * (first - second)
        assert abs(ratio[t == end][0] - second) <= 0.011 * (first - second)
        measured[condition] = (start, end)
    # The nominal car shifts inside the scenario's window; the heavier one on the grade ends after it.
    assert phases["inertia"][0] <= measured["nominal"][0] and measured["nominal"][1] <= phases["inertia"][1]
    assert measured["off-nominal"][1] > phases["inertia"][1]


def test_the_speeds_picked_out_of_the_log_are_those_python_can_reads(accuracy_table: ModuleType,
                                                                      tmp_path: Path) -> None:
    import can

    from clutch_gateway.dbc import load_database

    log = tmp_path / "shift.log"
    record_scenario("shift-1-2", log, seed=1, mismatch=0.05, duration=2.0)
    msg = load_database().get_message_by_name("RIG_Speeds")
    with can.LogReader(str(log)) as reader:
        frames = [f for f in reader if f.arbitration_id == msg.frame_id]
    decoded = [msg.decode(bytes(f.data), decode_choices=False) for f in frames]
    t, turbine, output = accuracy_table.log_speeds(log)
    assert len(frames) == 200
    assert np.array_equal(t, [f.timestamp for f in frames])
    assert np.array_equal(turbine, [v["TurbineSpeed"] for v in decoded])
    assert np.array_equal(output, [v["OutputSpeed"] for v in decoded])


def test_the_coverage_table_names_the_windows_below_the_goal(accuracy_table: ModuleType) -> None:
    def row(estimator: str, phase: str, seed: int, share: float) -> dict[str, object]:
        return {"rig": "default", "ticks": 100, "estimator": estimator, "mismatch": 0.05, "scenario": "step",
                "phase": phase, "clutch": "A", "condition": "nominal", "seed": seed, "within_2std": share}

    # ukf: both windows at or above 90 % on the mean of the seeds (one seed alone below);
    # model: its fill's mean 0.85, below.
    rows = [row("ukf", "fill_a", 0, 0.95), row("ukf", "fill_a", 1, 0.85), row("ukf", "engaged_a", 0, 0.99),
            row("model", "fill_a", 0, 0.80), row("model", "fill_a", 1, 0.90),
            row("model", "engaged_a", 0, 0.97)]
    table = accuracy_table.coverage_markdown(rows)
    lines = {line.split(" | ")[0].strip("| "): line
             for line in table.splitlines() if line.startswith("| ")}
    assert "all 2 at or above 90 %" in lines["ukf"]
    assert "**1 of 2 below**: 85 % step fill_a A nominal" in lines["model"]
    assert lines["valve"].endswith("| – |")


def test_a_log_the_rig_could_not_make_is_listed_and_left_out_of_the_tables(
        accuracy_table: ModuleType) -> None:
    good = {"scenario": "step", "rig": "default", "condition": "nominal", "mismatch": 0.1, "seed": 1,
            "estimator": "ukf", "clutch": "A", "phase": "fill_a", "window": "phase", "oil_c": "40",
            "span": None, "phase_order": 0, "rms": 0.01, "peak": 0.05, "mean_abs": 0.01,
            "within_2std": 0.95, "ticks": 100, "median_std": 0.02}
    failed = {"scenario": "warm-up", "rig": "default", "condition": "nominal", "mismatch": 0.1, "seed": 2,
              "diverged": "the rig's model diverged at t = 52.023 s (...)"}
    rows = [good, failed]
    assert accuracy_table.judged(rows) == [good]
    listed = accuracy_table.diverged_markdown(rows)
    assert "Not judged: 1 of the logs" in listed
    assert ("- warm-up, default rig, nominal, mismatch 0.1, seed 2: the rig's model diverged at"
            " t = 52.023 s") in listed
    table = accuracy_table.markdown(rows, "cmd", 1.0)
    assert table.count("| step | default |") == 1 and "| warm-up |" not in table and listed in table
    assert accuracy_table.diverged_markdown([good]) == ""
