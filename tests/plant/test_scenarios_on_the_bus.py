"""Acceptance on what the bus carries: the recorded frames, decoded with the DBC, show the
seed's step dynamics and a 1-2 upshift with torque and inertia phases.

The model-level tests (``test_hydraulics.py``, ``test_powertrain.py``) check the physics
on noiseless states; these check the same behaviour after sensors, quantisation, framing
and logging, with the default sensor noise, as a gateway will see it.
"""

from __future__ import annotations

from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from clutch_gateway.plant.scenario import load_scenario

LINE = 1.2  # MPa


def _series(db: cantools.database.can.Database, path: Path, message: str) -> dict[str, np.ndarray]:
    fid = db.get_message_by_name(message).frame_id
    rows: list[dict[str, float]] = []
    stamps: list[float] = []
    with can.LogReader(str(path)) as reader:
        for frame in reader:
            if frame.arbitration_id == fid:
                rows.append(db.decode_message(fid, frame.data))
                stamps.append(frame.timestamp)
    out = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    out["t"] = np.array(stamps)
    return out


@pytest.fixture(scope="module")
def step_a(record_log, db: cantools.database.can.Database) -> dict[str, np.ndarray]:  # type: ignore[no-untyped-def]
    return _series(db, record_log("step", ".log", seed=3), "RIG_PressuresA")


def test_step_clutch_pressure_lags_valve_output_during_fill(step_a: dict[str, np.ndarray]) -> None:
    fill = (step_a["t"] > 1.0) & (step_a["t"] < 1.4)
    assert np.max(step_a["PS4"][fill] - step_a["PS3"][fill]) >= 0.1


def test_step_all_pressures_reach_line_pressure(step_a: dict[str, np.ndarray]) -> None:
    held = (step_a["t"] > 1.8) & (step_a["t"] < 2.0)
    for sig in ("PS2", "PS3", "PS4"):
        assert np.mean(step_a[sig][held]) == pytest.approx(LINE, abs=0.03), sig


def test_step_release_feedback_falls_before_clutch(step_a: dict[str, np.ndarray]) -> None:
    def fall_time(sig: str) -> float:
        after = step_a["t"] > 2.0
        below = np.flatnonzero(after & (step_a[sig] < 0.1 * LINE))
        return float(step_a["t"][below[0]] - 2.0)

    ps2, ps3 = fall_time("PS2"), fall_time("PS3")
    # Seed: feedback pressure falls in about 40 ms, clutch pressure in about 60 ms (x2 bands).
    assert 0.020 <= ps2 <= 0.080
    assert 0.030 <= ps3 <= 0.120
    assert ps2 < ps3


def test_step_before_and_after_is_at_rest(step_a: dict[str, np.ndarray]) -> None:
    rest = (step_a["t"] < 0.9) | (step_a["t"] > 2.8)
    for sig in ("PS1", "PS2", "PS3", "PS4"):
        assert np.all(np.abs(step_a[sig][rest]) < 0.03), sig


@pytest.fixture(scope="module")
def shift(record_log, db: cantools.database.can.Database) -> dict[str, np.ndarray]:  # type: ignore[no-untyped-def]
    return _series(db, record_log("shift-1-2", ".log", seed=3, mismatch=0.05), "RIG_Speeds")


def test_shift_turbine_speed_goes_from_first_to_second_gear_ratio(shift: dict[str, np.ndarray]) -> None:
    phases = load_scenario("shift-1-2").phases
    t, turbine, output = shift["t"], shift["TurbineSpeed"], shift["OutputSpeed"]
    first = (t > phases["fill_b"][0] - 1.0) & (t < phases["fill_b"][0])
    locked = t > phases["locked"][0] + 0.3
    ratio_1 = np.median(turbine[first] / output[first])
    ratio_2 = np.median(turbine[locked] / output[locked])
    assert 1.3 < ratio_1 < 2.5
    assert ratio_2 == pytest.approx(1.0, abs=0.01)
    # Through the inertia phase the turbine is pulled down towards the output speed.
    inertia = (t >= phases["inertia"][0]) & (t <= phases["inertia"][1])
    slip = turbine[inertia] - output[inertia]
    assert slip[0] > 0.5 * (ratio_1 - 1) * output[inertia][0]
    assert slip[-1] < 0.2 * slip[0]


def test_shift_clutch_b_slip_vanishes_at_lock_up(shift: dict[str, np.ndarray]) -> None:
    phases = load_scenario("shift-1-2").phases
    locked = shift["t"] > phases["locked"][0] + 0.2
    slip_rpm = shift["TurbineSpeed"][locked] - shift["OutputSpeed"][locked]
    # Sensor noise (0.5 rpm per sensor) and 0.25 rpm quantisation: the mean slip is zero.
    assert abs(np.mean(slip_rpm)) < 1.0
    assert np.max(np.abs(slip_rpm)) < 5.0
