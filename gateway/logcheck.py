"""Check a CAN log against the contract: decode every frame, verify its E2E protection and period.

What ``clutch-gateway check`` prints: per message, frames, E2E failures and the observed
period; frames the DBC does not know, error, remote and CAN FD frames are counted, never
fatal. A record that is not a frame (unreadable, cut off, a timestamp that is not a time
or jumps more than :data:`~clutch_gateway.gateway.logs.MAX_GAP` ahead) is a
:class:`~clutch_gateway.gateway.errors.LogError` naming its line, as in ``replay``: both read through
:class:`~clutch_gateway.gateway.logs.LogFrames` and take time by the same
:class:`~clutch_gateway.gateway.logs.LogClock`,
so frames stamped earlier than the latest one are counted out of order and taken at the
latest time, and a period is never negative.

Periods are judged against the DBC's ``GenMsgCycleTime``: a message of at least
:data:`MIN_PERIOD_FRAMES` frames whose mean period is off by more than
:data:`PERIOD_TOLERANCE` (10 %) fails, as a lost frame in every ten would make it. The
estimate messages (``TCU_Estimate*``) go out at the estimator's rate, which the
configuration sets (the ISS observer at 100 Hz, every 10 ms), so their period is shown
against the DBC's but not judged.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
import cantools
from cantools.database.can import Database

from clutch_gateway.dbc.e2e import data_id
from clutch_gateway.gateway.e2e import E2EReceiver, E2EStatus
from clutch_gateway.gateway.estimators.base import CLUTCHES
from clutch_gateway.gateway.inputs import RIG_INPUTS
from clutch_gateway.gateway.logs import LogClock, LogFrames

#: Largest relative difference of a message's mean period from its DBC cycle time.
PERIOD_TOLERANCE = 0.10
#: Fewest frames of a message whose period is judged: a mean over fewer intervals says
#: little about a cycle (two frames sent by hand are not a cyclic message).
MIN_PERIOD_FRAMES = 10
#: Messages whose period the gateway's configuration sets, not the DBC.
ESTIMATOR_RATE_MESSAGES = frozenset(f"TCU_Estimate{c}" for c in CLUTCHES)


@dataclass
class MessageStats:
    """Counts of one DBC message in a log; times in ns of log time (since the first frame)."""

    name: str
    cycle_time: float | None = None
    frames: int = 0
    crc_errors: int = 0
    counter_errors: int = 0
    decode_errors: int = 0
    first_ns: int | None = None
    last_ns: int | None = None

    @property
    def mean_period(self) -> float | None:
        """Mean time between frames, s (None for fewer than two frames)."""
        if self.frames < 2 or self.first_ns is None or self.last_ns is None:
            return None
        return (self.last_ns - self.first_ns) * 1e-9 / (self.frames - 1)

    @property
    def period_judged(self) -> bool:
        """Whether :attr:`period_ok` holds a verdict (a DBC cycle, enough frames, not an estimate)."""
        return (
            self.cycle_time is not None
            and self.name not in ESTIMATOR_RATE_MESSAGES
            and self.frames >= MIN_PERIOD_FRAMES
        )

    @property
    def period_off(self) -> bool:
        """The mean period differs from the DBC cycle by more than :data:`PERIOD_TOLERANCE`."""
        mean, cycle = self.mean_period, self.cycle_time
        return mean is not None and cycle is not None and abs(mean - cycle) > PERIOD_TOLERANCE * cycle

    @property
    def period_ok(self) -> bool:
        """Not a judged message whose period is off."""
        return not (self.period_judged and self.period_off)

    def period_remark(self) -> str | None:
        """What to say of a period off the DBC's (its verdict or why there is none), or None."""
        if not self.period_off:
            return None
        if self.name in ESTIMATOR_RATE_MESSAGES:
            return "the estimator's rate, not judged"
        if self.frames < MIN_PERIOD_FRAMES:
            return f"fewer than {MIN_PERIOD_FRAMES} frames, not judged"
        return f"off by more than {PERIOD_TOLERANCE:.0%}"


@dataclass
class LogCheck:
    """Result of :func:`check_messages` and :func:`check_log`."""

    messages: dict[str, MessageStats] = field(default_factory=dict)
    unknown: int = 0
    error_frames: int = 0
    remote_frames: int = 0
    fd_frames: int = 0
    out_of_order: int = 0
    channel: str | None = None
    other_channels: int = 0

    @property
    def failures(self) -> int:
        """Frames of known messages that failed decoding, CRC or counter checks."""
        return sum(m.crc_errors + m.counter_errors + m.decode_errors for m in self.messages.values())

    @property
    def period_failures(self) -> list[MessageStats]:
        """The messages whose mean period is off their DBC cycle time."""
        return [m for m in self.messages.values() if not m.period_ok]


def _check(db: Database, frames: Iterator[tuple[int, can.Message]]) -> LogCheck:
    result = LogCheck()
    receivers: dict[int, tuple[cantools.database.can.Message, E2EReceiver, MessageStats]] = {}
    for msg in db.messages:
        cycle = msg.cycle_time * 1e-3 if msg.cycle_time else None
        stats = MessageStats(msg.name, cycle)
        result.messages[msg.name] = stats
        receivers[msg.frame_id] = (msg, E2EReceiver(data_id(msg)), stats)
    for t_ns, frame in frames:
        if frame.is_error_frame:
            result.error_frames += 1
            continue
        if frame.is_remote_frame:
            result.remote_frames += 1
            continue
        if frame.is_fd:
            result.fd_frames += 1
            continue
        entry = receivers.get(frame.arbitration_id) if not frame.is_extended_id else None
        if entry is None:
            result.unknown += 1
            continue
        msg, receiver, stats = entry
        stats.frames += 1
        stats.first_ns = t_ns if stats.first_ns is None else stats.first_ns
        stats.last_ns = t_ns
        payload = bytes(frame.data)
        # cantools decodes a payload longer than the message from its first bytes: strict
        # means exactly the DBC's length, as the gateway's input checks take it.
        if len(payload) != msg.length:
            stats.decode_errors += 1
            continue
        try:
            msg.decode(payload, decode_choices=False)
        except (cantools.database.DecodeError, ValueError):
            stats.decode_errors += 1
            continue
        status = receiver.check(frame.data)
        if status is E2EStatus.WRONG_CRC:
            stats.crc_errors += 1
        elif status not in (E2EStatus.INITIAL, E2EStatus.OK):
            # A lost frame is accepted as data but is still a counter error in a log check.
            stats.counter_errors += 1
    return result


def check_messages(db: Database, frames: Iterable[can.Message]) -> LogCheck:
    """Decode (strictly) and E2E-check every frame of ``frames`` (finite timestamps, s)."""
    clock = LogClock(max_gap=None)
    result = _check(db, clock.timed(frames))
    result.out_of_order = clock.out_of_order
    return result


def check_log(db: Database, path: Path, *, channel: str | None = None) -> LogCheck:
    """:func:`check_messages` over the log at ``path`` (any format python-can reads).

    Parameters
    ----------
    db : cantools Database
        The contract.
    path : Path
        The log.
    channel : str, optional
        Check only the frames of this channel (:func:`clutch_gateway.gateway.logs.channel_name`); the
        others are counted in ``other_channels``.

    Raises
    ------
    LogError
        If the log cannot be read, holds no frames or a bad record, or carries the rig's
        messages on several channels and no ``channel`` is chosen
        (:class:`clutch_gateway.gateway.logs.LogFrames`), named by its file and line or frame.
    """
    rig = {db.get_message_by_name(name).frame_id for name in RIG_INPUTS}
    frames = LogFrames(path, skip_bad=False, channel=channel, rig_ids=rig)
    result = _check(db, frames.timed())
    result.out_of_order = frames.clock.out_of_order
    result.channel = channel
    result.other_channels = frames.other_channels
    return result
