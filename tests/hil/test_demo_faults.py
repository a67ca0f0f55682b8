"""Communication faults live: the rig injects them on the virtual bus while the gateway runs.

Each case is one short demo (rig and gateway in one 1 kHz loop, :func:`clutch_gateway.hil.demo.run_demo`)
with one fault at :data:`T`, and judges what the gateway counted (exactly, by the rules
of docs/faults.md, from what the rig reports it injected) and what its estimates said
around the fault, read back from the demo's capture as a user would with candump. The
estimator is ``model`` on both clutches: current-driven and ``ok`` whenever its inputs
are, so every flag it carries comes from the inputs.

The loop runs on a shared machine: a tick it is late for is simulated but neither sent
nor faulted, and a long stall is a gap in the frames that times inputs out. Counts of
timeouts are therefore bounded from below only, and a flag is looked for in the
fault's window, not at a given tick, and the recovery in the last estimates sent, not
in the last 0.1 s of the clock. A run in which the machine stalled the loop for longer
than :data:`STALL` is run again, up to :data:`RUNS` times: a stall of a few ms times
inputs out (after 5 periods of the 1 ms messages) and says nothing about the gateway.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import can
import pytest

from clutch_gateway.dbc import load_database
from clutch_gateway.hil.demo import DemoResult, DemoSettings, run_demo

DURATION = 0.9
#: Every fault starts here: the gateway has seen every message for 0.4 s.
T = 0.4
#: Longest lateness of a tick that leaves a run worth judging, s.
STALL = 0.02
RUNS = 3
#: Estimates judged for the recovery: the last 0.1 s of those sent.
LAST = 100
OK, DEGRADED, INVALID = 1, 2, 3

_DB = load_database()
_ESTIMATE = {c: _DB.get_message_by_name(f"TCU_Estimate{c}") for c in "AB"}


@dataclass(frozen=True)
class Case:
    spec: str
    #: Gateway counts per frame the fault changed.
    crc: int = 0
    malformed: int = 0
    #: Counter errors: per frame changed, and once per burst of lost frames.
    counter_per_frame: int = 0
    counter_per_burst: int = 0
    #: Timeouts at least (once a burst is long enough to time its message out).
    timeouts: int = 0
    #: Clutches whose estimate must go out flagged (degraded or invalid) after T.
    flagged: str = ""


CASES = (
    Case("crc:RIG_PressuresA@0.4x2", crc=1, counter_per_burst=1),
    Case("dlc:RIG_PressuresB=6@0.4x2", malformed=1, counter_per_burst=1),
    # Eight lost current frames: 9 ms without one, past the 5 ms timeout.
    Case("drop:RIG_Solenoid@0.4x8", counter_per_burst=1, timeouts=1, flagged="AB"),
    # Six repeated counters: the leaky score reaches its limit of 5.
    Case("counter-freeze:RIG_PressuresA@0.4x6", counter_per_frame=1, flagged="A"),
    Case("counter-jump:RIG_Speeds=5@0.4", counter_per_frame=1),
    # Less than a period late: the frames keep their order and nothing is wrong.
    Case("delay:RIG_PressuresB=0.5ms@0.4+0.1"),
)


def _statuses(capture: Path, clutch: str) -> list[tuple[float, int]]:
    msg = _ESTIMATE[clutch]
    with can.LogReader(str(capture)) as reader:
        return [(m.timestamp, int(msg.decode(m.data, decode_choices=False)["Status"]))
                for m in reader if m.arbitration_id == msg.frame_id]


@pytest.fixture(scope="module", params=CASES, ids=lambda c: c.spec)
def faulted(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
            ) -> tuple[Case, DemoResult]:
    case: Case = request.param
    out = tmp_path_factory.mktemp("demo")
    settings = DemoSettings(duration=DURATION, out_dir=out, scenario="step", estimator="model",
                            faults=(case.spec,))
    for _ in range(RUNS):
        result = run_demo(settings)
        if result.lateness.maximum <= STALL:
            break
    return case, result


def test_the_gateway_counts_what_the_rig_injected(faulted: tuple[Case, DemoResult]) -> None:
    case, result = faulted
    (injected,) = result.faults
    if injected.count == 0:
        pytest.fail(f"{case.spec}: the loop skipped every tick of the fault; nothing was injected")
    counts = result.counts.inputs
    # Each case is one burst: a tick skipped inside it is neither framed nor counted on,
    # so the frames the rig changed stay consecutive for the receiver's counter check.
    assert counts.crc_errors == case.crc * injected.count
    assert counts.malformed == case.malformed * injected.count
    assert counts.counter_errors == case.counter_per_frame * injected.count + case.counter_per_burst
    assert counts.timeouts >= case.timeouts
    # The capture replays to the same counts.
    again = result.replayed.counts.inputs
    assert (again.crc_errors, again.malformed, again.counter_errors) == (
        counts.crc_errors, counts.malformed, counts.counter_errors)


def test_estimates_are_flagged_while_their_inputs_are_bad_and_recover(
        faulted: tuple[Case, DemoResult]) -> None:
    case, result = faulted
    for clutch in "AB":
        statuses = _statuses(result.capture, clutch)
        before = [s for t, s in statuses if 0.2 <= t < T]
        window = [s for t, s in statuses if T <= t < T + 0.1]
        end = [s for _, s in statuses[-LAST:]]
        assert before and OK in before, (clutch, before)
        if clutch in case.flagged:
            assert {DEGRADED, INVALID} & set(window), (clutch, case.spec, window)
        # Whatever the fault did, the estimate is ok again once its inputs are.
        assert OK in end, (clutch, case.spec, end)
