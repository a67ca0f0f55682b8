"""Properties of the gateway end to end, frames in and frames out (hypothesis).

A :class:`~clutch_gateway.gateway.core.GatewayCore` with the registry's estimators (every one of them on
some clutch) is fed rig frames with any in-range values, held or changing, with gaps,
corrupted and foreign frames in between, and ticked at its rate. Every frame it sends is
a classic 8-byte frame of a TCU message, sealed (cantools' CRC) with a counter that runs
on by one, decodes to finite values inside the DBC's ranges, and carries what the core's
own last estimate says, clamped; no estimator faults on what the input checks let through.
"""

from __future__ import annotations

import math

import can
import pytest
from cantools.autosar.end_to_end import compute_profile2_crc
from hypothesis import given, settings
from hypothesis import strategies as st

from clutch_gateway.dbc.units import PA_PER_MPA
from clutch_gateway.gateway.config import GatewayConfig
from clutch_gateway.gateway.core import ESTIMATE_MESSAGES, STATUS_MESSAGE, GatewayCore, GatewayState
from clutch_gateway.gateway.estimators.base import CLUTCHES, Status
from clutch_gateway.gateway.estimators.registry import BUILTIN
from clutch_gateway.gateway.inputs import RIG_INPUTS

from .strategies import CODECS, DB, frame, sealed

RATE_HZ = 1000.0
#: Every message the gateway may send: the estimates, the status and whatever else the DBC has it send.
TCU = {m.frame_id: m.name for m in DB.messages if "TCU" in m.senders}


def _configs() -> list[dict[str, str]]:
    """Clutch -> estimator, so that every registered estimator runs on a clutch it serves."""
    specs = BUILTIN
    on_a = [n for n, s in sorted(specs.items()) if "A" in s.clutches]
    on_b = [n for n, s in sorted(specs.items()) if "B" in s.clutches]
    pairs = max(len(on_a), len(on_b))
    return [{"A": on_a[i % len(on_a)], "B": on_b[i % len(on_b)]} for i in range(pairs)]


CONFIGS = _configs()


def _rig_frames(data: st.DataObject, t: float, counters: dict[str, int], tick: int) -> list[can.Message]:
    """One rig millisecond: each message sealed with its next counter, or dropped."""
    out = []
    for name in RIG_INPUTS:
        if name == "RIG_Speeds" and tick % 10:
            continue
        if data.draw(st.sampled_from([True] * 9 + [False]), label=f"send {name}"):
            counters[name] = (counters.get(name, -1) + 1) % 16
            codec = CODECS[name]
            out.append(can.Message(timestamp=t, arbitration_id=codec.frame_id, is_extended_id=False,
                                   data=sealed(data, codec, counters[name])))
    return out


def _check_frame(core: GatewayCore, msg: can.Message, counters: dict[int, int]) -> None:
    assert not (msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd)
    name = TCU[msg.arbitration_id]
    payload = bytes(msg.data)
    assert msg.dlc == len(payload) == 8
    assert payload[0] == compute_profile2_crc(payload, CODECS[name].data_id)
    counter = payload[1] & 0x0F
    if msg.arbitration_id in counters:
        assert counter == (counters[msg.arbitration_id] + 1) % 16
    counters[msg.arbitration_id] = counter
    decoded = DB.get_message_by_name(name).decode(payload, decode_choices=False)
    for sig, (lo, hi) in CODECS[name].ranges().items():
        # cantools scales in floating point: 65535 * 0.0001 is 6.5535000000000005.
        assert math.isfinite(decoded[sig]) and lo - 1e-9 <= decoded[sig] <= hi + 1e-9, (sig, decoded[sig])
    if name not in ESTIMATE_MESSAGES.values() and name != STATUS_MESSAGE:
        return
    if name == STATUS_MESSAGE:
        assert GatewayState(decoded["State"]) is core.state
        c = core.inputs.counts()
        got = (decoded["CrcErrors"], decoded["CounterErrors"], decoded["Timeouts"], decoded["Overruns"])
        assert got == tuple(min(n, core.count_max) for n in (c.crc_errors, c.counter_errors, c.timeouts, 0))
        return
    clutch = name[-1]
    est = core.last_estimates[clutch]
    assert decoded["Source"] == int(est.source)
    assert decoded["Status"] == int(est.status)
    lo, hi = CODECS[name].ranges()["ClutchPressure"]
    scale = 1e-4
    if math.isnan(est.pressure):
        assert est.status in (Status.INIT, Status.INVALID)
        std_max = CODECS[name].ranges()["ClutchPressureStd"][1]
        assert decoded["ClutchPressure"] == 0.0 and abs(decoded["ClutchPressureStd"] - std_max) < 1e-9
    else:
        want = min(max(est.pressure / PA_PER_MPA, lo), hi)
        assert abs(decoded["ClutchPressure"] - want) <= scale / 2 + 1e-9


def core_property(chosen: dict[str, str], data: st.DataObject) -> None:
    """Drawn rig traffic through a core with the estimators ``chosen``; every frame out checked."""
    core = GatewayCore(DB, GatewayConfig(estimators=chosen, rate_hz=RATE_HZ))
    rig_counters: dict[str, int] = {}
    foreign_counters: dict[int, int] = {}
    sent_counters: dict[int, int] = {}
    period = 1.0 / RATE_HZ
    t = data.draw(st.sampled_from([0.0, 1.0, 1.7e9]), label="start")
    n_ticks = data.draw(st.integers(1, 150), label="ticks")
    silent_from = data.draw(st.integers(0, 200), label="rig silent from")
    for k in range(n_ticks):
        t += period
        inbox = _rig_frames(data, t - period / 2, rig_counters, k) if k < silent_from else []
        if data.draw(st.sampled_from([False] * 7 + [True]), label="foreign"):
            inbox.append(frame(data, t - period / 4, foreign_counters))
        for msg in inbox:
            core.on_frame(msg, msg.timestamp)
        out = core.tick(t)
        ids = [m.arbitration_id for m in out]
        assert ids == sorted(ids) and len(set(ids)) == len(ids)
        for msg in out:
            _check_frame(core, msg, sent_counters)
    assert core.faults == {}, core.faults
    assert core.estimator_errors == 0
    counts = core.counts()
    assert counts.rejected_outputs == 0
    assert set(core.last_estimates) == set(CLUTCHES)


@pytest.mark.parametrize("chosen", CONFIGS, ids=lambda c: ",".join(f"{k}={v}" for k, v in c.items()))
@settings(max_examples=12)
@given(data=st.data())
def test_every_frame_sent_is_sealed_in_range_and_true_to_the_estimate(
    chosen: dict[str, str], data: st.DataObject
) -> None:
    core_property(chosen, data)
