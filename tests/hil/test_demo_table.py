"""The demo's live table tells the truth: rows on their schedule, statuses as sent, overruns counted.

The loop runs on an injected clock (:class:`FakeTime`): time passes only when the loop
sleeps or reads the clock, so a run has exactly the stalls a test gives it, on any
machine, however loaded.
"""

from __future__ import annotations

import io
import json
import math
from collections import Counter
from pathlib import Path

import can
import pytest

from clutch_gateway.dbc import load_database
from clutch_gateway.dbc.ticker import MAX_LATE_TICKS
from clutch_gateway.gateway.estimators.base import Estimate, Source, Status
from clutch_gateway.gateway.logcheck import check_log
from clutch_gateway.hil import demo as demo_module
from clutch_gateway.hil.demo import (
    DemoInterrupted,
    DemoSettings,
    RowSchedule,
    format_row,
    overrun_warning,
    run_demo,
)

from .fake_time import FakeTime

_DB = load_database()
_ESTIMATE = {c: _DB.get_message_by_name(f"TCU_Estimate{c}") for c in "AB"}
_STATUS = _DB.get_message_by_name("TCU_GatewayStatus")


def _rows(table: str) -> list[list[str]]:
    """The table's rows after its header, split into their '|' columns."""
    return [[c.strip() for c in line.split("|")] for line in table.splitlines()[1:]]


def test_a_row_shows_the_status_and_source_its_estimate_went_out_with() -> None:
    estimates = {
        "A": Estimate(0.9e6, 0.01e6, Source.MODEL, Status.DEGRADED),
        "B": Estimate(math.nan, math.nan, Source.UKF, Status.INVALID),
    }
    row = format_row(1.25, {"A": 1.0e6, "B": 0.2e6}, estimates, skipped=7)
    t, a, b, skipped = (c.strip() for c in row.split("|"))
    assert t == "1.250"
    assert a.split() == ["1.000", "0.900", "degraded", "model"]
    # No value is sent with an invalid estimate, and none is shown.
    assert b.split() == ["0.200", "-", "invalid", "ukf"]
    assert skipped == "7"


def test_rows_are_due_on_their_schedule_whatever_ticks_ran() -> None:
    rows = RowSchedule(100)
    assert list(rows.due(0)) == [(0, True)]
    assert list(rows.due(57)) == []
    assert list(rows.due(100)) == [(100, True)]
    # Ticks 101-349 skipped: row 200 had no tick, row 300 shows tick 350.
    assert list(rows.due(350)) == [(200, False), (300, True)]
    assert list(rows.due(399)) == []
    # The run ended at tick 399: rows 400 and 500 of a 600-tick run never had one.
    assert list(rows.remaining(600)) == [400, 500]


def test_a_stalled_loop_still_prints_every_row_and_warns_of_its_overruns(tmp_path: Path) -> None:
    # The 151st sleep (before tick 150, which sleeps until 0.2 ms before its deadline)
    # loses 0.25 s: tick 150 runs late and ticks 151-399 are skipped. The old table
    # printed only the ticks at multiples of the print period that ran, and so left out
    # rows 0.2 and 0.3 and showed none of the skipped ticks.
    fake = FakeTime(stalls={151: 0.25})
    out = io.StringIO()
    result = run_demo(
        DemoSettings(duration=0.6, out_dir=tmp_path, scenario="step", print_period=0.1),
        out=out,
        clock=fake.clock,
        sleep=fake.sleep,
    )
    rows = _rows(out.getvalue())
    assert [r[0] for r in rows] == ["0.000", "0.100", "0.200", "0.300", "0.400", "0.500"]
    assert "no tick ran" in rows[2][1] and "no tick ran" in rows[3][1]
    assert [r[-1] for r in rows if len(r) == 4] == ["0", "0", "249", "0"]
    assert result.overruns == 249 and result.ticks == 600
    warning = overrun_warning(result)
    assert warning is not None and warning.startswith("warning: the loop skipped 41.5 % of its 1 ms ticks")
    live = json.loads(result.report.read_text())["live"]
    assert (live["ticks"], live["ticks_run"], live["ticks_skipped"]) == (600, 351, 249)
    assert live["skipped_percent"] == pytest.approx(100 * 249 / 600)


def test_an_on_time_loop_does_not_warn(tmp_path: Path) -> None:
    fake = FakeTime()
    result = run_demo(
        DemoSettings(duration=0.3, out_dir=tmp_path, scenario="step"), clock=fake.clock, sleep=fake.sleep
    )
    assert result.overruns == 0
    assert overrun_warning(result) is None


def test_the_table_says_what_the_capture_and_the_report_say(tmp_path: Path) -> None:
    # Eight lost current frames at 0.4 s flag both clutches (tests/hil/test_demo_faults.py);
    # a row every tick, so every estimate sent is in the table.
    fake = FakeTime()
    out = io.StringIO()
    result = run_demo(
        DemoSettings(
            duration=0.6,
            out_dir=tmp_path,
            scenario="step",
            estimator="model",
            print_period=0.001,
            faults=("drop:RIG_Solenoid@0.4x8",),
        ),
        out=out,
        clock=fake.clock,
        sleep=fake.sleep,
    )
    table = {}
    for t, a, b, _ in _rows(out.getvalue()):
        table[round(float(t) * 1000)] = {"A": tuple(a.split()[2:]), "B": tuple(b.split()[2:])}
    assert len(table) == 600
    sent: dict[int, dict[str, tuple[str, ...]]] = {}
    with can.LogReader(str(result.capture)) as reader:
        for msg in reader:
            for clutch, message in _ESTIMATE.items():
                if msg.arbitration_id == message.frame_id:
                    v = message.decode(msg.data, decode_choices=False)
                    sent.setdefault(round(msg.timestamp * 1000), {})[clutch] = (
                        Status(int(v["Status"])).name.lower(),
                        Source(int(v["Source"])).name.lower(),
                    )
    assert table == sent
    flagged = {s for row in table.values() for s, _ in row.values()} - {"ok", "init"}
    assert flagged, "the fault flagged no estimate: the comparison proves nothing"
    by_status = {c: Counter(row[c][0] for row in table.values()) for c in "AB"}
    live = json.loads(result.report.read_text())["live"]["estimates_sent_by_status"]
    assert {c: Counter(live[c]) for c in "AB"} == by_status
    assert result.live_statuses == live


def test_where_no_tick_is_skipped_the_capture_is_causal_and_replays_to_the_live_estimates(
    tmp_path: Path,
) -> None:
    # Each tick of the gateway sees what the rig sent before its deadline, and the rig's
    # frames of that tick go out after it: the capture is in time order, and its replay
    # gives every tick the same inputs. Before, the gateway answered frames stamped after
    # its own answer (4061 frames out of order in 2 s) and the two differed by 0.079 MPa.
    fake = FakeTime()
    result = run_demo(
        DemoSettings(duration=2.0, out_dir=tmp_path, scenario="step", seed=1),
        clock=fake.clock,
        sleep=fake.sleep,
    )
    assert result.overruns == 0
    assert check_log(_DB, result.capture).out_of_order == 0
    # The live value is decoded from its frame (0.1 kPa steps), the replayed one is not.
    assert set(result.live_vs_replay) == {"A", "B"}
    assert all(diff <= 0.5e-4 + 1e-12 for diff in result.live_vs_replay.values()), result.live_vs_replay


def test_a_stop_ends_the_live_run_with_the_capture_closed(tmp_path: Path) -> None:
    # A report left by an earlier run would sit next to a capture it does not describe.
    (tmp_path / "report.json").write_text("{}")
    fake = FakeTime(stop_at=301)
    with pytest.raises(DemoInterrupted) as caught:
        run_demo(
            DemoSettings(duration=0.6, out_dir=tmp_path, scenario="step"),
            clock=fake.clock,
            sleep=fake.sleep,
            stop=fake.stop,
        )
    stopped = caught.value
    assert stopped.stage == "live" and stopped.at == pytest.approx(0.3)
    assert stopped.kept == (tmp_path / "demo.log",)
    assert "at demo time 0.300 s" in stopped.line() and str(tmp_path / "demo.log") in stopped.line()
    with can.LogReader(str(tmp_path / "demo.log")) as reader:
        frames = list(reader)
    last = frames[-1]
    assert last.arbitration_id == _STATUS.frame_id
    assert _STATUS.decode(last.data)["State"] == "stopping"
    # At the deadline after the last tick that ran (0.300 s), after the rig's frames of it.
    assert last.timestamp == pytest.approx(0.301)
    assert not (tmp_path / "report.json").exists() and not (tmp_path / "plot.png").exists()


def test_ctrl_c_while_the_plot_is_written_keeps_the_capture_and_report_only(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def half_a_plot(path: Path, *args: object, **kwargs: object) -> None:
        path.write_bytes(b"\x89PNG")
        raise KeyboardInterrupt

    monkeypatch.setattr(demo_module, "plot_replay", half_a_plot)
    fake = FakeTime()
    with pytest.raises(DemoInterrupted) as caught:
        run_demo(
            DemoSettings(duration=0.3, out_dir=tmp_path, scenario="step"), clock=fake.clock, sleep=fake.sleep
        )
    assert caught.value.stage == "report"
    assert caught.value.kept == (tmp_path / "demo.log", tmp_path / "report.json")
    assert caught.value.line().startswith("interrupted while writing the report and plot, after the whole")
    assert json.loads((tmp_path / "report.json").read_text())["live"]["ticks"] == 300
    assert not (tmp_path / "plot.png").exists()


def test_ticks_skipped_in_a_short_stall_run_late_unsent_and_replay_to_the_live_estimates(
    tmp_path: Path,
) -> None:
    # Sleeps 301 and 901 lose 20 ms each: about 20 ticks after each are skipped. They used
    # to be neither sent nor run, so the next tick stepped the estimators over 21 ms where
    # the replay of the capture steps every 1 ms, and the two parted by up to 0.01 MPa.
    # Now the gateway runs them late, each at its own time, and sends nothing for them.
    fake = FakeTime(stalls={301: 0.02, 901: 0.02})
    result = run_demo(
        DemoSettings(duration=1.2, out_dir=tmp_path, scenario="step", seed=1),
        clock=fake.clock,
        sleep=fake.sleep,
    )
    assert 30 <= result.overruns <= 40 and result.ran_late == result.overruns
    assert check_log(_DB, result.capture).out_of_order == 0
    sent_ticks = set()
    with can.LogReader(str(result.capture)) as reader:
        for msg in reader:
            if msg.arbitration_id == _ESTIMATE["A"].frame_id:
                sent_ticks.add(round(msg.timestamp * 1000))
    assert len(sent_ticks) == 1200 - result.overruns and 310 not in sent_ticks
    # Every tick stepped live as in the replay, which ticks once more, at the stop frame.
    for c in "AB":
        assert result.counts.clutches[c].steps + 1 == result.replayed.counts.clutches[c].steps
    assert all(diff <= 0.5e-4 + 1e-12 for diff in result.live_vs_replay.values()), result.live_vs_replay


def test_a_stall_longer_than_the_late_ticks_run_is_skipped_without_running(tmp_path: Path) -> None:
    # 0.25 s (249 ticks, above MAX_LATE_TICKS): the gateway does not run them, so a loop
    # whose ticks all take longer than its period cannot spend ever longer catching up.
    assert MAX_LATE_TICKS < 249
    fake = FakeTime(stalls={151: 0.25})
    result = run_demo(
        DemoSettings(duration=0.6, out_dir=tmp_path, scenario="step"), clock=fake.clock, sleep=fake.sleep
    )
    assert result.overruns == 249 and result.ran_late == 0
    # The replay steps its estimators through the stall while their inputs last; live did not.
    for c in "AB":
        assert result.counts.clutches[c].steps + 1 < result.replayed.counts.clutches[c].steps


def test_a_gateway_slower_than_its_period_still_sends(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Every gateway tick takes 1.5 periods of the fake clock. Were late ticks always run,
    # each catch-up would make the next stall longer, up to MAX_LATE_TICKS, and one tick
    # in thirty would be sent (65 of 2000). A catch-up that costs more than half a period
    # a tick has the next stall passed over, as before: two ticks in five are sent.
    fake = FakeTime()
    tick = demo_module.GatewayCore.tick

    def slow_tick(self: demo_module.GatewayCore, now: float, *, send: bool = True) -> list[can.Message]:
        fake.t += 1.5e-3
        return tick(self, now, send=send)

    monkeypatch.setattr(demo_module.GatewayCore, "tick", slow_tick)
    result = run_demo(
        DemoSettings(duration=2.0, out_dir=tmp_path, scenario="step"), clock=fake.clock, sleep=fake.sleep
    )
    ran = result.ticks - result.overruns
    assert sum(result.live_statuses["A"].values()) == ran
    assert ran >= result.ticks // 3
    assert 0 < result.ran_late <= ran
