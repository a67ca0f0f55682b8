"""The rig on a real SocketCAN vcan0, seen through the standard tools (see conftest.py for where this runs).

The guest that runs these on hosts without CAN is software-emulated (QEMU TCG): Python
runs there 15-40x slower than on the host, so the plant cannot keep its 1 ms tick and,
by design, skips the ticks it is late for. The assertions are therefore about behaviour:
exact frame accounting against the plant's own summary, E2E and decoding of every frame,
a clean exit on SIGTERM, and periods by their median, bounded from above only where the
count of skipped ticks proves the median is set by the schedule rather than by the
machine's speed. Traffic at the rig's real rate comes from a log recorded on the host
and played by canplayer.
"""

from __future__ import annotations

import math
import re
import signal
import subprocess
import time
from collections import Counter
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from cantools.autosar.end_to_end import compute_profile2_crc

from clutch_gateway.dbc import load_database
from clutch_gateway.dbc.e2e import data_id
from clutch_gateway.plant.rig import TICK

CHANNEL = "vcan0"
#: The checkout's contract, as a user passes it to ``cantools decode``.
DBC = Path(__file__).resolve().parents[2] / "dbc" / "clutch_rig.dbc"
#: Generous guard for one command: the plant's numba compilation alone takes minutes in the guest.
PROCESS_TIMEOUT = 480

_SUMMARY = re.compile(r"sent (\d+) frames in (\d+) ticks; skipped ticks (\d+); send errors (\d+)")
#: RIG_Solenoid, one per tick the plant sends.
SOLENOID = load_database().get_message_by_name("RIG_Solenoid").frame_id


def run(args: list[str], env: dict[str, str], stdin_text: str | None = None
        ) -> subprocess.CompletedProcess[str]:
    return subprocess.run(args, env=env, input=stdin_text, capture_output=True, text=True,
                          timeout=PROCESS_TIMEOUT, check=False)


#: Ticks the plant must have sent before it is stopped: two, for a period between them (in
#: the emulated guest, with a CPU-bound process beside it, the plant sends one tick in
#: ten seconds or fewer).
LIVE_TICKS = 2


def test_live_plant_frames_decode_with_valid_e2e_at_their_periods(candump, tools, tool_env,  # type: ignore[no-untyped-def]
                                                                  db: cantools.database.can.Database) -> None:
    # The plant runs until SIGTERM, once it has sent LIVE_TICKS ticks, and must then exit
    # cleanly and say what it sent.
    plant = subprocess.Popen([tools.clutch_plant, "run", "--interface", "socketcan", "--channel", CHANNEL,
                              "--scenario", "step", "--duration", "900"],
                             env=tool_env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + PROCESS_TIMEOUT
        while (plant.poll() is None and time.monotonic() < deadline
               and sum(1 for line in candump.lines() if f" {SOLENOID:03X}#" in line) < LIVE_TICKS):
            time.sleep(0.25)
        plant.send_signal(signal.SIGTERM)
        out, err = plant.communicate(timeout=PROCESS_TIMEOUT)
    finally:
        if plant.poll() is None:
            plant.kill()
            plant.communicate()
    assert plant.returncode == 0, err
    print(out)  # its timing, for the report of a failure
    summary = _SUMMARY.search(out)
    assert summary, out
    sent, ticks, skipped, send_errors = map(int, summary.groups())
    assert send_errors == 0
    assert ticks - skipped >= LIVE_TICKS, f"stopped before it sent {LIVE_TICKS} ticks:\n{out}{err}"
    frames = candump.collect(sent)
    assert len(frames) == sent, "the kernel did not deliver every frame the plant sent"

    decoded = run([tools.cantools, "decode", "--single-line", str(DBC)], tool_env,
                  stdin_text=candump.path.read_text())
    assert decoded.returncode == 0, decoded.stderr
    lines = decoded.stdout.splitlines()
    assert len(lines) == len(frames)
    names = []
    for line in lines:
        m = re.search(r" :: (\w+)\(", line)
        assert m and m[1] in {msg.name for msg in db.messages}, f"cantools could not decode: {line}"
        names.append(m[1])

    # The periods are judged below, against what the plant says it skipped: a check of them
    # against the DBC would fail wherever the plant cannot keep its 1 kHz (the guest).
    check = run([tools.clutch_gateway, "check", "--no-period-check", str(candump.path)], tool_env)
    assert check.returncode == 0, f"CRC or counter errors:\n{check.stdout}{check.stderr}"

    # Every tick the plant sends carries each 1 ms message once; RIG_Speeds goes with the
    # ticks that are multiples of 10 ms, tick 0 (always sent) included.
    sent_ticks = ticks - skipped
    counts = Counter(names)
    assert counts["RIG_Solenoid"] == counts["RIG_PressuresA"] == counts["RIG_PressuresB"] == sent_ticks
    assert 1 <= counts["RIG_Speeds"] <= math.ceil(ticks / 10)
    assert sum(counts.values()) == sent

    for name in ("RIG_PressuresA", "RIG_Speeds"):
        stamps = [f.timestamp for n, f in zip(names, frames, strict=True) if n == name]
        if len(stamps) < 2:
            continue
        cycle_time = db.get_message_by_name(name).cycle_time
        assert cycle_time is not None
        period = cycle_time * 1e-3
        median = float(np.median(np.diff(stamps)))
        # Never faster than the DBC period (half of it allows for the send jitter).
        assert median >= period / 2, name
        # Of n frames sent, at most `missed` gaps between them span more than one period:
        # with fewer than half the gaps long, the median gap is one period, whatever the
        # machine's speed. In the emulated guest the plant misses most ticks, and this bound
        # only applies where it keeps up (on a host with vcan0).
        missed = math.ceil(ticks * TICK / period) - len(stamps)
        if 2 * missed < len(stamps) - 1:
            assert median <= 1.5 * period, name


def test_canplayer_replay_of_a_recorded_log_is_captured_frame_for_frame(candump, tools, tool_env,  # type: ignore[no-untyped-def]
                                                                       rig_logs: dict[str, Path]) -> None:
    log = rig_logs["step"]
    with can.LogReader(str(log)) as reader:
        recorded = [(msg.arbitration_id, bytes(msg.data)) for msg in reader]
    assert recorded

    # With the log's own timing: 3 s of traffic at the rig's rate, through the kernel.
    play = run([tools.canplayer, "-I", str(log)], tool_env)
    assert play.returncode == 0, play.stderr
    captured = [(f.can_id, f.data) for f in candump.collect(len(recorded))]
    assert len(captured) == len(recorded)
    assert [i for i, _ in captured] == [i for i, _ in recorded]
    assert captured == recorded


def test_a_frame_with_a_bad_crc_is_one_crc_error(candump, tools, tool_env,  # type: ignore[no-untyped-def]
                                                db: cantools.database.can.Database) -> None:
    msg = db.get_message_by_name("RIG_PressuresA")
    good = bytearray(8)  # counter 0
    crc = compute_profile2_crc(bytes(good), data_id(msg))
    assert crc is not None
    good[0] = crc
    bad = bytearray(8)
    bad[1] = 0x01  # counter 1, the next one: only the CRC can be at fault
    assert compute_profile2_crc(bytes(bad), data_id(msg)) != bad[0], "the 'bad' frame's CRC is valid"
    for payload in (good, bad):
        send = run([tools.cansend, CHANNEL, f"{msg.frame_id:03X}#{payload.hex().upper()}"], tool_env)
        assert send.returncode == 0, send.stderr
    assert [f.data for f in candump.collect(2)] == [bytes(good), bytes(bad)]

    check = run([tools.clutch_gateway, "check", str(candump.path)], tool_env)
    assert check.returncode == 1, check.stdout + check.stderr
    rows = {line.split()[0]: line.split()[1:] for line in check.stdout.splitlines()[1:-1]}
    frames, _period, crc_errors, counter_errors, decode_errors = rows["RIG_PressuresA"]
    assert (frames, crc_errors, counter_errors, decode_errors) == ("2", "1", "0", "0")
    assert check.stdout.rstrip().endswith("failures 1")


def test_socketcan_tests_in_guest(guest_run) -> None:  # type: ignore[no-untyped-def]
    print(guest_run.stdout)  # everything, with each test's notes, in the captured output
    print(guest_run.stderr[-3000:])
    outcomes = guest_run.outcomes()
    if guest_run.status != 0 or outcomes != {"passed": len(guest_run.nodeids)}:
        pytest.fail(f"in the vcan-vm guest (exit status {guest_run.status}, outcomes {outcomes}, "
                    f"{len(guest_run.nodeids)} selected):\n{guest_run.report()}", pytrace=False)
