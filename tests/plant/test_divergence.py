"""A rig whose model leaves the physically possible stops, loudly, instead of sending what it computed.

The one case found (issue 14's accuracy table, 1 log of 300): the warm-up at mismatch 0.10,
seed 2, where clutch B's spool crosses its overlap at 0.35 m/s in hot oil at 52.02 s and the
fixed-step integration of its feedback chamber breaks away (-52 MPa in one tick). Before this
check the rig sent that as sensor frames clamped to their DBC ranges.
"""

from __future__ import annotations

from pathlib import Path

import can
import numpy as np
import pytest

from clutch_gateway.plant.cli import main
from clutch_gateway.plant.errors import PlantError, SimulationError
from clutch_gateway.plant.parameters import load_parameter_sets
from clutch_gateway.plant.rig import Rig, _first_unsound
from clutch_gateway.plant.scenario import load_scenario
from clutch_gateway.plant.sensors import CHANNEL_INDEX, CHANNELS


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


def test_the_rig_stops_at_the_tick_its_model_diverges() -> None:
    rig = Rig(load_scenario("warm-up"), load_parameter_sets(), seed=2, mismatch=0.10)
    rig.run(52000)
    with pytest.raises(SimulationError, match=r"diverged at t = 52\.02\d s .*ps2_b -5\d\.\d MPa") as err:
        rig.run(1000)
    assert isinstance(err.value, PlantError)
    assert "seed 2, mismatch 0.1" in str(err.value)


def test_record_ends_with_one_error_line_and_keeps_what_it_wrote(tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "w.log"
    args = ["record", "--scenario", "warm-up", "--seed", "2", "--mismatch", "0.10", "--duration", "53",
            "--out", str(out)]
    assert main(args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: the rig's model diverged at t = 52.02"), err
    with can.LogReader(str(out)) as reader:
        stamps = [m.timestamp for m in reader]
    # Every block simulated before the one it diverged in is in the log, and nothing after.
    assert 51.0 < stamps[-1] < 52.02
