"""The DBC obeys every rule of the signal contract (issue: rig emulator and signal contract)."""

from __future__ import annotations

import subprocess
import sys

import cantools
import cantools.autosar
import pytest

from clutch_gateway.dbc import dbc_path
from clutch_gateway.dbc.busload import bus_load, frame_bits
from clutch_gateway.dbc.codec import MessageCodec
from clutch_gateway.dbc.e2e import counter_of, crc_ok, data_id

EXPECTED = {
    "RIG_Solenoid": ({"CurrentA", "CurrentB"}, 1),
    "RIG_PressuresA": ({"PS1", "PS2", "PS3", "PS4"}, 1),
    "RIG_PressuresB": ({"PS1", "PS2", "PS3", "PS4"}, 1),
    "RIG_Speeds": ({"EngineSpeed", "TurbineSpeed", "OutputSpeed"}, 10),
    "TCU_SolenoidCommand": ({"CurrentCmdA", "CurrentCmdB", "ControlStateA", "ControlStateB"}, 1),
    "TCU_EstimateA": ({"ClutchPressure", "ClutchPressureStd", "Source", "Status"}, None),
    "TCU_EstimateB": ({"ClutchPressure", "ClutchPressureStd", "Source", "Status"}, None),
    "TCU_GatewayStatus": ({"CrcErrors", "CounterErrors", "Timeouts", "Overruns", "State"}, 100),
    "TCU_GatewayHealth": ({"Malformed", "RangeClamps", "PhysicalClamps", "EstimatorErrors"}, 100),
    "TCU_EstimatorHealth": ({"CovarianceRepairs", "NisRejections", "NisAlarms", "Reinits"}, 100),
}
#: The status messages: every count a 12-bit unsigned integer saturating at 4095.
COUNT_MESSAGES = ("TCU_GatewayStatus", "TCU_GatewayHealth", "TCU_EstimatorHealth")
UNITS = {
    "CurrentA": "A",
    "CurrentB": "A",
    "CurrentCmdA": "A",
    "CurrentCmdB": "A",
    "PS1": "MPa",
    "PS2": "MPa",
    "PS3": "MPa",
    "PS4": "MPa",
    "EngineSpeed": "rpm",
    "TurbineSpeed": "rpm",
    "OutputSpeed": "rpm",
    "ClutchPressure": "MPa",
    "ClutchPressureStd": "MPa",
}
# (resolution at most, range at least covered) per physical quantity
RESOLUTION = {"MPa": (0.001, (0.0, 2.5)), "A": (0.001, (0.0, 2.0)), "rpm": (0.5, (0.0, 8000.0))}


def test_message_and_signal_names_are_the_contract(db: cantools.database.can.Database) -> None:
    assert {m.name for m in db.messages} == set(EXPECTED)
    for name, (signals, _) in EXPECTED.items():
        msg = db.get_message_by_name(name)
        assert {s.name for s in msg.signals} == signals | {"CRC", "Counter"}, name


def test_frames_are_classic_11_bit_dlc_8(db: cantools.database.can.Database) -> None:
    for msg in db.messages:
        assert not msg.is_extended_frame and not msg.is_fd
        assert msg.frame_id < 0x800
        assert msg.length == 8


def test_cycle_times(db: cantools.database.can.Database) -> None:
    for name, (_, cycle) in EXPECTED.items():
        msg = db.get_message_by_name(name)
        assert msg.cycle_time is not None and msg.cycle_time > 0
        if cycle is not None:
            assert msg.cycle_time == cycle, name


def test_senders_are_rig_and_tcu(db: cantools.database.can.Database) -> None:
    assert {n.name for n in db.nodes} == {"RIG", "TCU"}
    for msg in db.messages:
        assert msg.senders == (["RIG"] if msg.name.startswith("RIG_") else ["TCU"])


@pytest.mark.parametrize("name", sorted(UNITS))
def test_units_resolution_and_range(db: cantools.database.can.Database, name: str) -> None:
    unit = UNITS[name]
    resolution, (lo, hi) = RESOLUTION[unit]
    for msg in db.messages:
        if name not in {s.name for s in msg.signals}:
            continue
        sig = msg.get_signal_by_name(name)
        assert sig.unit == unit
        assert sig.scale <= resolution
        if name != "ClutchPressureStd":
            assert sig.minimum <= lo and sig.maximum >= hi
        raw_max = sig.offset + sig.scale * (2**sig.length - 1)
        assert sig.maximum <= raw_max + 1e-9, "declared range exceeds what the bits hold"


def test_estimate_choices(db: cantools.database.can.Database) -> None:
    for name in ("TCU_EstimateA", "TCU_EstimateB"):
        msg = db.get_message_by_name(name)
        source = msg.get_signal_by_name("Source").choices
        status = msg.get_signal_by_name("Status").choices
        assert [str(source[k]) for k in sorted(source)] == ["none", "model", "valve", "ukf", "iss", "smo"]
        assert [str(status[k]) for k in sorted(status)] == ["init", "ok", "degraded", "invalid"]


def test_e2e_layout_and_data_ids(db: cantools.database.can.Database) -> None:
    ids = []
    for msg in db.messages:
        crc = msg.get_signal_by_name("CRC")
        counter = msg.get_signal_by_name("Counter")
        assert (crc.start, crc.length, crc.byte_order) == (0, 8, "little_endian")
        assert (counter.start, counter.length, counter.byte_order) == (8, 4, "little_endian")
        ids.append(data_id(msg))
    assert len(set(ids)) == len(ids), "every message needs its own E2E data ID"


def test_sealed_frame_checks_with_cantools_profile2(db: cantools.database.can.Database) -> None:
    msg = db.get_message_by_name("RIG_PressuresA")
    payload = MessageCodec(msg).encode_one({"PS1": 0.8, "PS2": 1.1, "PS3": 0.35, "PS4": 1.2}, counter=21)
    assert counter_of(payload) == 21 % 16
    assert cantools.autosar.end_to_end.check_profile2_crc(payload, data_id(msg))
    corrupted = bytes([payload[0], payload[1], payload[2] ^ 0x04]) + payload[3:]
    assert not crc_ok(corrupted, data_id(msg))
    decoded = msg.decode(payload)
    assert decoded["PS3"] == pytest.approx(0.35, abs=0.00025)


def test_strict_encoding_rejects_out_of_range(db: cantools.database.can.Database) -> None:
    msg = db.get_message_by_name("RIG_Solenoid")
    with pytest.raises(cantools.database.EncodeError):
        msg.encode({"CRC": 0, "Counter": 0, "CurrentA": -0.5, "CurrentB": 0.0}, strict=True)
    with pytest.raises(ValueError, match=r"CurrentA: -0.5 outside \[0, 6.5535\]"):
        MessageCodec(msg).encode_one({"CurrentA": -0.5, "CurrentB": 0.0}, counter=0)


def test_counts_are_12_bit_and_saturate_at_4095(db: cantools.database.can.Database) -> None:
    for name in COUNT_MESSAGES:
        msg = db.get_message_by_name(name)
        for sig in msg.signals:
            if sig.name in ("CRC", "Counter", "State"):
                continue
            assert (sig.length, sig.scale, sig.offset, sig.is_signed) == (12, 1, 0, False), (name, sig.name)
            assert (sig.minimum, sig.maximum) == (0, 4095), (name, sig.name)
        assert "saturate at 4095" in (msg.comment or ""), name


def test_bus_load_under_70_percent_of_1_mbit(db: cantools.database.can.Database) -> None:
    # Without a controller the gateway sends no command: the open-loop schedule.
    load = bus_load(db, periods_ms={"TCU_SolenoidCommand": 0})
    # 3 x 1 kHz rig frames, 100 Hz speeds, 2 x 1 kHz estimates, 3 x 10 Hz status and health.
    assert load.frames_per_second == pytest.approx(5130.0)
    assert load.nominal == pytest.approx(5130 * frame_bits(8, worst_case_stuffing=False) / 1e6)
    assert load.worst_case < 0.70


def test_closed_loop_bus_load_fits_1_mbit(db: cantools.database.can.Database) -> None:
    # The 1 ms command on top: 6130 frames/s, 68 % nominal, 83 % with worst-case stuffing.
    load = bus_load(db)
    assert load.frames_per_second == pytest.approx(6130.0)
    assert load.nominal < 0.70
    assert load.worst_case == pytest.approx(6130 * frame_bits(8, worst_case_stuffing=True) / 1e6)
    assert load.worst_case < 0.85


def test_command_states(db: cantools.database.can.Database) -> None:
    msg = db.get_message_by_name("TCU_SolenoidCommand")
    for name in ("ControlStateA", "ControlStateB"):
        choices = msg.get_signal_by_name(name).choices
        assert [str(choices[k]) for k in sorted(choices)] == ["off", "active", "hold"]
    assert msg.receivers == {"RIG"}


def test_frame_bits_match_the_can_standard() -> None:
    # 8 data bytes: 111 bits without stuffing, at most 24 stuff bits (Davis et al. 2007).
    assert frame_bits(8, worst_case_stuffing=False) == 111
    assert frame_bits(8, worst_case_stuffing=True) == 135
    assert frame_bits(0, worst_case_stuffing=True) == 47 + 8


def test_cantools_dump_and_strict_load_pass() -> None:
    run = subprocess.run(
        [sys.executable, "-m", "cantools", "dump", str(dbc_path())],
        capture_output=True,
        text=True,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    assert "TCU_GatewayStatus" in run.stdout
    cantools.database.load_file(str(dbc_path()), strict=True)
