"""Properties of the gateway's frame checks on arbitrary frames (hypothesis).

Any ID (standard or extended, in the DBC or not), any payload length (classic 0..8, CAN
FD up to 64, a classic frame longer than 8), remote, error and FD flags, sealed or
corrupted payloads and any counter sequence go into :class:`clutch_gateway.gateway.inputs.InputMonitor`
(what the live loop and the replay call per frame), :class:`clutch_gateway.gateway.e2e.E2EReceiver` and
:func:`clutch_gateway.gateway.logcheck.check_messages` (what ``clutch-gateway check`` calls). Nothing
raises, every frame is counted exactly once, and a value reaches an input only from a
frame a reference check (cantools' CRC, a counter model kept here) accepts.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping
from itertools import pairwise

import can
from cantools.autosar.end_to_end import compute_profile2_crc
from hypothesis import given, settings
from hypothesis import strategies as st

from clutch_gateway.gateway.e2e import E2EReceiver, E2EStatus
from clutch_gateway.gateway.estimators.base import CLUTCHES, InputState
from clutch_gateway.gateway.inputs import RIG_INPUTS, TIME_TOLERANCE, FrameKind, InputMonitor
from clutch_gateway.gateway.logcheck import check_messages

from .strategies import BY_ID, CODECS, DB, frame_list

RIG_IDS = {CODECS[n].frame_id for n in RIG_INPUTS}


class Reference:
    """The frame checks written out again from the documentation of :mod:`clutch_gateway.gateway.inputs`.

    cantools' CRC; per message a last good counter, a counter-fault score (+1 per bad
    counter, -1 per good one, saturating), the time of the last accepted frame and a
    timeout checked on each of its frames and on a poll.
    """

    def __init__(self, timeout_periods: int, max_bad_counters: int) -> None:
        self.max_bad_counters = max_bad_counters
        self.last: dict[int, int] = {}
        self.score: Counter[int] = Counter()
        self.accepted_at: dict[int, float] = {}
        self.timed_out: set[int] = set()
        self.timeouts = 0
        self.timeout = {CODECS[n].frame_id: timeout_periods * DB.get_message_by_name(n).cycle_time * 1e-3
                        for n in RIG_INPUTS}

    def check_timeout(self, ident: int, now: float) -> None:
        """Count the message's timeout once, when it is first seen silent for too long."""
        at = self.accepted_at.get(ident)
        silent = at is not None and now - at >= self.timeout[ident] - TIME_TOLERANCE
        if silent and ident not in self.timed_out:
            self.timed_out.add(ident)
            self.timeouts += 1

    def state(self, ident: int, now: float) -> InputState:
        """OK while fresh with the score below the limit; STALE up to two timeouts; else INVALID."""
        at = self.accepted_at.get(ident)
        if at is None:
            return InputState.INVALID
        age, limit = now - at, self.timeout[ident] - TIME_TOLERANCE
        if age < limit and self.score[ident] < self.max_bad_counters:
            return InputState.OK
        return InputState.STALE if age < 2 * self.timeout[ident] - TIME_TOLERANCE else InputState.INVALID

    def kind(self, msg: can.Message) -> tuple[FrameKind, str | None]:
        """What the monitor must make of ``msg``, and for a rejection, which count it goes to."""
        if msg.is_error_frame:
            return FrameKind.ERROR, None
        if msg.is_remote_frame:
            return FrameKind.REMOTE, None
        if msg.is_fd:
            return FrameKind.FD, None
        codec = BY_ID.get(msg.arbitration_id)
        if msg.is_extended_id or codec is None:
            return FrameKind.UNKNOWN, None
        if msg.arbitration_id not in RIG_IDS:
            return FrameKind.IGNORED, None
        ident, data = msg.arbitration_id, bytes(msg.data)
        self.check_timeout(ident, msg.timestamp)
        if len(data) != 8:
            return FrameKind.REJECTED, "malformed"
        if compute_profile2_crc(data, codec.data_id) != data[0]:
            return FrameKind.REJECTED, "crc"
        counter, last = data[1] & 0x0F, self.last.get(ident)
        self.last[ident] = counter
        if last is not None and (counter - last) % 16 != 1:
            self.score[ident] = min(self.score[ident] + 1, self.max_bad_counters)
            return FrameKind.REJECTED, "counter"
        self.score[ident] = max(self.score[ident] - 1, 0)
        self.accepted_at[ident] = msg.timestamp
        self.timed_out.discard(ident)
        return FrameKind.ACCEPTED, None


def _si(name: str, payload: bytes) -> list[float]:
    """Values of an accepted payload in SI, decoded by cantools."""
    decoded = DB.get_message_by_name(name).decode(payload, decode_choices=False)
    return [float(decoded[s]) * f for s, f in RIG_INPUTS[name].items()]


def _si_ranges() -> Mapping[str, list[tuple[float, float]]]:
    out = {}
    for name, factors in RIG_INPUTS.items():
        ranges = CODECS[name].ranges()
        out[name] = [(ranges[s][0] * f, ranges[s][1] * f) for s, f in factors.items()]
    return out


SI_RANGES = _si_ranges()


def monitor_property(data: st.DataObject) -> None:
    """Arbitrary frames into an :class:`InputMonitor`, checked against :class:`Reference`."""
    periods = data.draw(st.sampled_from([1, 2, 5]), label="timeout periods")
    limit = data.draw(st.sampled_from([1, 2, 3, 5]), label="max bad counters")
    monitor = InputMonitor(DB, timeout_periods=periods, max_bad_counters=limit)
    ref = Reference(periods, limit)
    expected: Counter[str] = Counter()
    msgs = frame_list(data)
    for msg in msgs:
        before = {n: list(st_.values) for n, st_ in monitor.messages.items()}
        kind, count = ref.kind(msg)
        assert monitor.on_frame(msg, msg.timestamp) is kind
        expected[count or kind.value] += 1
        for name, state in monitor.messages.items():
            assert monitor.state(state, msg.timestamp)[0] is ref.state(state.frame_id, msg.timestamp), name
            if kind is FrameKind.ACCEPTED and state.frame_id == msg.arbitration_id:
                assert state.values == _si(name, bytes(msg.data))
                bounds = zip(state.values, SI_RANGES[name], strict=True)
                assert all(lo - 1e-6 <= v <= hi + 1e-6 for v, (lo, hi) in bounds)
            else:
                assert state.values == before[name] or all(
                    math.isnan(a) and math.isnan(b) for a, b in zip(state.values, before[name], strict=True)
                )
    c = monitor.counts()
    assert (c.malformed, c.crc_errors, c.counter_errors) == (
        expected["malformed"], expected["crc"], expected["counter"])
    assert (c.unknown, c.ignored, c.error_frames, c.remote_frames, c.fd_frames) == (
        expected["unknown"], expected["ignored"], expected["error"], expected["remote"], expected["fd"])
    for st_ in monitor.messages.values():
        assert st_.frames == st_.accepted + st_.malformed + st_.crc_errors + st_.counter_errors
        assert 0 <= st_.counter_score <= limit
    # Whatever came in, an input is NaN exactly when it is invalid, and otherwise finite.
    now = msgs[-1].timestamp + data.draw(st.sampled_from([0.0, 1e-3, 0.02, 1.0]), label="poll")
    monitor.poll(now)
    for ident in ref.timeout:
        ref.check_timeout(ident, now)
    assert monitor.counts().timeouts == ref.timeouts
    for clutch in CLUTCHES:
        for m in monitor.clutch_inputs(clutch, now).measurements():
            assert math.isnan(m.value) if m.state is InputState.INVALID else math.isfinite(m.value)
            assert m.age >= 0.0


def logcheck_property(data: st.DataObject) -> None:
    """Arbitrary frames into :func:`check_messages`: each counted once, in the right count."""
    msgs = frame_list(data)
    result = check_messages(DB, msgs)
    flagged = [m for m in msgs if m.is_error_frame or m.is_remote_frame or m.is_fd]
    known = [m for m in msgs if m not in flagged and not m.is_extended_id and m.arbitration_id in BY_ID]
    assert result.error_frames == sum(m.is_error_frame for m in msgs)
    assert result.remote_frames == sum(m.is_remote_frame and not m.is_error_frame for m in msgs)
    assert result.error_frames + result.remote_frames + result.fd_frames == len(flagged)
    assert result.unknown == len(msgs) - len(flagged) - len(known)
    for name, stats in result.messages.items():
        codec = CODECS[name]
        mine = [bytes(m.data) for m in known if m.arbitration_id == codec.frame_id]
        assert stats.frames == len(mine)
        # A payload that is not the DBC's 8 bytes cannot be decoded strictly, whatever its CRC.
        whole = [p for p in mine if len(p) == 8]
        assert stats.decode_errors == len(mine) - len(whole)
        good = [p for p in whole if compute_profile2_crc(p, codec.data_id) == p[0]]
        assert stats.crc_errors == len(whole) - len(good)
        counters = [p[1] & 0x0F for p in good]
        assert stats.counter_errors == sum((b - a) % 16 != 1 for a, b in pairwise(counters))


@settings(max_examples=200)
@given(data=st.data())
def test_input_monitor_takes_values_only_from_frames_that_pass_the_reference_checks(
    data: st.DataObject,
) -> None:
    monitor_property(data)


@settings(max_examples=150)
@given(data=st.data())
def test_log_check_counts_every_frame_once(data: st.DataObject) -> None:
    logcheck_property(data)


@settings(max_examples=200)
@given(data_id_=st.integers(0, 255), data=st.data())
def test_e2e_receiver_classifies_as_the_profile2_check(data_id_: int, data: st.DataObject) -> None:
    rx = E2EReceiver(data_id_)
    last: int | None = None
    for _ in range(data.draw(st.integers(1, 30))):
        payload = bytearray(data.draw(st.binary(max_size=12)))
        if len(payload) >= 2 and data.draw(st.booleans()):
            payload[0] = compute_profile2_crc(bytes(payload), data_id_)
        status = rx.check(payload)
        if len(payload) < 2 or compute_profile2_crc(bytes(payload), data_id_) != payload[0]:
            assert status is E2EStatus.WRONG_CRC
            assert rx.last_counter == last
            continue
        counter = payload[1] & 0x0F
        delta = None if last is None else (counter - last) % 16
        assert status is {None: E2EStatus.INITIAL, 0: E2EStatus.REPEATED, 1: E2EStatus.OK}.get(
            delta, E2EStatus.WRONG_SEQUENCE)
        assert status.accepted is (delta in (None, 1))
        last = counter
        assert rx.last_counter == last
