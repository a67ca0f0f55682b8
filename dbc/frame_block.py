"""A block of the rig's CAN frames as flat lists, before or instead of a ``can.Message`` each.

Building a :class:`can.Message` costs about 2.5 us a frame, formatting it into a candump
line as much again: for ``clutch-plant record``, which writes three frames a tick, that
was a third of its time. A :class:`FrameBlock` holds what those frames are (standard-ID
data frames, received, on one channel: what the rig's framer makes) so that a candump
writer formats its lines straight from the lists, and any other consumer takes
:meth:`FrameBlock.messages`, the very messages the framer would have built.
"""

from __future__ import annotations

from dataclasses import dataclass

import can

#: Bytes a frame takes in :attr:`FrameBlock.data`, whatever its length.
SLOT_BYTES = 8


@dataclass(frozen=True)
class FrameBlock:
    """Classic CAN data frames, 11-bit IDs, received (python-can's ``is_rx``), in time order.

    Parameters
    ----------
    channel : str
        The channel of every frame.
    stamps : list of float
        Each frame's timestamp, s.
    frame_ids : list of int
        Each frame's arbitration ID.
    lengths : list of int
        Each frame's DLC, 0-8.
    data : bytes
        :data:`SLOT_BYTES` bytes a frame, the first ``length`` of them its payload.
    """

    channel: str
    stamps: list[float]
    frame_ids: list[int]
    lengths: list[int]
    data: bytes

    def __len__(self) -> int:
        return len(self.stamps)

    def messages(self) -> list[can.Message]:
        """The frames as ``can.Message`` objects."""
        blob, channel = self.data, self.channel
        # Positional, in python-can 4's order (timestamp, arbitration_id, is_extended_id,
        # is_remote_frame, is_error_frame, channel, dlc, data): keywords cost a third more,
        # a microsecond a frame. tests/plant/test_frames.py checks every field.
        return [
            can.Message(stamp, frame_id, False, False, False, channel, length,
                        bytearray(blob[offset : offset + length]))
            for stamp, frame_id, length, offset in zip(
                self.stamps, self.frame_ids, self.lengths, range(0, SLOT_BYTES * len(self), SLOT_BYTES),
                strict=True,
            )
        ]
