"""Check a CAN log against the contract: decode every frame, verify its E2E protection.

What ``clutch-gateway check`` prints: per message, frames, E2E failures and the observed
period; frames the DBC does not know, error, remote and CAN FD frames are counted, never
fatal. A record that is not a frame (unreadable, cut off, a timestamp that is not a time)
is a :class:`~gateway.errors.LogError` naming its line, as in ``replay``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import can
import cantools
from cantools.database.can import Database

from dbc.e2e import data_id
from gateway.e2e import E2EReceiver, E2EStatus
from gateway.logs import LogFrames


@dataclass
class MessageStats:
    """Counts of one DBC message in a log."""

    name: str
    frames: int = 0
    crc_errors: int = 0
    counter_errors: int = 0
    decode_errors: int = 0
    first: float | None = None
    last: float | None = None

    @property
    def mean_period(self) -> float | None:
        """Mean time between frames, s (None for fewer than two frames)."""
        if self.frames < 2 or self.first is None or self.last is None:
            return None
        return (self.last - self.first) / (self.frames - 1)


@dataclass
class LogCheck:
    """Result of :func:`check_messages`."""

    messages: dict[str, MessageStats] = field(default_factory=dict)
    unknown: int = 0
    error_frames: int = 0
    remote_frames: int = 0
    fd_frames: int = 0

    @property
    def failures(self) -> int:
        """Frames of known messages that failed decoding, CRC or counter checks."""
        return sum(m.crc_errors + m.counter_errors + m.decode_errors for m in self.messages.values())


def check_messages(db: Database, frames: Iterable[can.Message]) -> LogCheck:
    """Decode (strictly) and E2E-check every frame of ``frames``."""
    result = LogCheck()
    receivers: dict[int, tuple[cantools.database.can.Message, E2EReceiver, MessageStats]] = {}
    for msg in db.messages:
        stats = MessageStats(msg.name)
        result.messages[msg.name] = stats
        receivers[msg.frame_id] = (msg, E2EReceiver(data_id(msg)), stats)
    for frame in frames:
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
        stats.first = frame.timestamp if stats.first is None else stats.first
        stats.last = frame.timestamp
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


def check_log(db: Database, path: Path) -> LogCheck:
    """:func:`check_messages` over the log at ``path`` (any format python-can reads).

    Raises
    ------
    LogError
        If the log cannot be read or holds a bad record (:class:`gateway.logs.LogFrames`),
        named by its file and line or frame.
    """
    return check_messages(db, LogFrames(path, skip_bad=False))
