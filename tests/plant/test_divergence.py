"""A rig whose model leaves the physically possible stops, loudly, instead of sending what it computed.

The one case found (issue 14's accuracy table, 1 log of 300): the warm-up at mismatch 0.10,
seed 2, where clutch B's spool crossed its overlap at 0.35 m/s in hot oil at 52.02 s and the
fixed 0.125 ms step broke away (-52 MPa in one tick); the same seed at the off-nominal
condition at 44.04 s. The error-controlled step (``hydraulics.STEP_TOLERANCE``) integrates
both to the end; the check that stopped them stays, and is tested here on a forced failure.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from clutch_gateway.plant import rig as rig_module
from clutch_gateway.plant.cli import main
from clutch_gateway.plant.effects import NOMINAL, condition
from clutch_gateway.plant.errors import PlantError, SimulationError
from clutch_gateway.plant.parameters import load_parameter_sets
from clutch_gateway.plant.rig import SOUND_PRESSURE, Rig, _first_unsound
from clutch_gateway.plant.scenario import load_scenario
from clutch_gateway.plant.sensors import CHANNEL_INDEX, CHANNELS

_PRESSURES = [CHANNEL_INDEX[name] for name in CHANNELS if name.startswith("ps")]
_PS2_B = CHANNEL_INDEX["ps2_b"]


def test_the_first_unsound_row_is_found() -> None:
    truth = np.zeros((5, len(CHANNELS)))
    truth[:, CHANNEL_INDEX["ps3_b"]] = 1.2e6
    truth[:, CHANNEL_INDEX["engine_speed"]] = 200.0
    assert _first_unsound(truth) == -1
    truth[3, CHANNEL_INDEX["ps2_b"]] = -52e6
    assert _first_unsound(truth) == 3
    truth[1, CHANNEL_INDEX["turbine_speed"]] = np.nan
    assert _first_unsound(truth) == 1
    # Speeds and currents are not pressures: a large value there is no divergence.
    ok = np.zeros((2, len(CHANNELS)))
    ok[:, CHANNEL_INDEX["engine_speed"]] = 5e7
    assert _first_unsound(ok) == -1


@pytest.mark.parametrize(("name", "fall"), [("nominal", 52.0), ("off-nominal", 44.0)])
def test_the_warm_up_that_broke_away_runs_through_the_spools_return(name: str, fall: float) -> None:
    # Clutch B's current falls to 0 A at `fall` in oil at 82-84 degC; the fixed step broke
    # away 23 ms (nominal) and 36 ms (off-nominal) later.
    rig = Rig(load_scenario("warm-up"), load_parameter_sets(), seed=2, mismatch=0.10,
              condition=NOMINAL if name == "nominal" else condition(name))
    rig.run(round((fall - 0.5) / rig_module.TICK))
    block = rig.run(600)
    assert block.times[-1] > fall + 0.09
    ps = block.truth[:, _PRESSURES]
    lo, hi = SOUND_PRESSURE
    assert np.isfinite(block.truth).all() and lo <= ps.min() and ps.max() <= hi
    # Physically so, not only within the check's bounds: the feedback chamber stays
    # between tank (less a few kPa of flow transient) and the line.
    ps2 = block.truth[:, _PS2_B]
    assert ps2.min() > -20e3 and ps2.max() < 1.5e6
    # The spool ran back: PS2 fell from the line pressure to under 0.1 MPa.
    assert ps2[block.times < fall].max() > 1.0e6 and ps2[-1] < 0.1e6


def _poisoned_from(tick: int) -> Any:
    """``rig._run_packed`` with clutch B's feedback pressure set to -52 MPa from ``tick`` on:
    a forced divergence the compiled check must report, as it did the fixed step's."""
    original = rig_module._run_packed

    def run(buffer: np.ndarray, layout: np.ndarray, *args: Any) -> int:
        tick0 = args[3]
        if tick0 >= tick:
            # x_b's entry 4 (p_f) in the rig's buffer.
            buffer[layout[rig_module._XB, 0] + 4] = -52e6
        return int(original(buffer, layout, *args))

    return run


def test_the_rig_stops_at_the_tick_its_model_diverges(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(rig_module, "_run_packed", _poisoned_from(2000))
    rig = Rig(load_scenario("step"), load_parameter_sets(), seed=2, mismatch=0.10)
    rig.run(1000)
    rig.run(1000)
    with pytest.raises(SimulationError, match=r"diverged at t = 2\.000 s .*ps2_b -52 MPa") as err:
        rig.run(1000)
    assert isinstance(err.value, PlantError)
    assert "scenario step, seed 2, mismatch 0.1" in str(err.value)


def test_record_ends_with_one_error_line_and_keeps_what_it_wrote(tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str],
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(rig_module, "_run_packed", _poisoned_from(2000))
    out = tmp_path / "w.log"
    args = ["record", "--scenario", "step", "--seed", "2", "--mismatch", "0.10", "--out", str(out)]
    assert main(args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: the rig's model diverged at t = 2.000"), err
    with can.LogReader(str(out)) as reader:
        stamps = [m.timestamp for m in reader]
    # Every block simulated before the one it diverged in is in the log, and nothing after.
    assert 1.99 < stamps[-1] < 2.0
