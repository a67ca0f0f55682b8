"""``benchmarks/shift_windows.py``: the shift's phases where a log's speed frames show them."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path
from types import ModuleType

import can
import pytest

from clutch_gateway.dbc import load_database

ROOT = Path(__file__).resolve().parents[2]
PHASES = {"fill_b": (7.5, 7.7), "torque": (7.7, 7.95), "inertia": (7.95, 8.36), "locked": (8.36, 10.0)}
RPM = 60.0 / (2.0 * math.pi)


@pytest.fixture(scope="module")
def windows() -> ModuleType:
    spec = importlib.util.spec_from_file_location("shift_windows", ROOT / "benchmarks" / "shift_windows.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["shift_windows"] = module
    spec.loader.exec_module(module)
    return module


def _write_shift(path: Path, *, start: float | None, lock: float) -> None:
    """Speed frames at 100 Hz: first gear (ratio 1.6) until ``start``, then the slip closes linearly."""
    message = load_database().get_message_by_name("RIG_Speeds")
    w_c = 150.0
    with can.Logger(str(path)) as log:
        for k in range(1000):
            t = k * 0.01
            if start is None or t < start:
                w_t = 1.6 * w_c
            else:
                w_t = w_c * (1.0 + 0.6 * max(0.0, (lock - t) / (lock - start)))
            # The CRC is not checked by the measurement (the rig's own log): any value does.
            data = message.encode({"CRC": 0, "Counter": k % 16, "EngineSpeed": 1500.0,
                                   "TurbineSpeed": w_t * RPM, "OutputSpeed": w_c * RPM})
            log(can.Message(timestamp=1000.0 + t, arbitration_id=message.frame_id, data=data,
                            is_extended_id=False))


def test_the_inertia_phase_is_where_the_ratio_falls_and_the_slip_closes(windows: ModuleType,
                                                                       tmp_path: Path) -> None:
    log = tmp_path / "shift.log"
    _write_shift(log, start=8.0, lock=8.45)
    got = windows.shift_phase_windows(log, PHASES)
    # 1 % below 1.6 is reached 12 ms after the slip starts (a 0.6 ratio fall over 0.45 s),
    # seen at the next 10 ms frame; the slip falls below 1 rad/s 5 ms before lock-up.
    assert got["inertia"][0] == pytest.approx(8.02, abs=1e-6)
    assert got["inertia"][1] == pytest.approx(8.45, abs=1e-6)
    assert got["torque"] == (PHASES["torque"][0], got["inertia"][0])
    assert got["locked"] == (got["inertia"][1], PHASES["locked"][1])
    assert got["fill_b"] == PHASES["fill_b"]


def test_a_log_without_a_shift_keeps_the_scenarios_windows(windows: ModuleType, tmp_path: Path) -> None:
    log = tmp_path / "no-shift.log"
    _write_shift(log, start=None, lock=8.45)
    assert windows.shift_phase_windows(log, PHASES) == PHASES
