"""candump ``-L`` logs written in blocks, byte for byte as python-can writes them.

:class:`can.CanutilsLogWriter` formats and writes each frame on its own; a replay or a
recording writes hundreds of thousands. :class:`CandumpWriter` formats each frame by
the same rules (below) into a list and writes :data:`BLOCK_LINES` lines at once; the
tests hold its files to python-can's, byte for byte, over every kind of frame.

python-can's rules, kept here as they are: the first frame's timestamp (0 if it has
none) is the floor of every later one (a frame stamped earlier, or not at all, is
written at that first timestamp; the floor never moves); a frame without a channel is
on ``vcan0``, a channel of digits is written ``can<N>``; an error frame is ID
``20000080`` with no direction; a remote frame is ``id#R`` (no DLC); CAN FD is
``id##<flags>data``; every other line ends with ``R`` (received) or ``T`` (sent).

A frame read from a candump log can carry its own line (:class:`CandumpLine`): when
the reader knows the line is the one these rules give back, a replay's output takes
it as it is instead of formatting the frame again.
"""

from __future__ import annotations

import locale
from collections.abc import Sequence
from pathlib import Path

import can
from can.io.canutils import CAN_ERR_BUSERROR, CAN_ERR_FLAG, CANFD_BRS, CANFD_ESI

from clutch_gateway.dbc.frame_block import SLOT_BYTES, FrameBlock

#: Lines formatted before they are written together (about 200 kB).
BLOCK_LINES = 4096

#: The ID field of every error frame.
_ERROR_ID = f"{CAN_ERR_FLAG | CAN_ERR_BUSERROR:08X}"

#: python-can's channel of a frame that has none.
DEFAULT_CHANNEL = "vcan0"


class CandumpLine(can.Message):
    """A frame read from a candump log, with its record when writing the frame gives that record back.

    Attributes
    ----------
    line : str or None
        The record, newline included, byte for byte what :class:`CandumpWriter` writes of
        this frame when it is stamped at or after the writer's floor; None when the reader
        could not tell (the writer then formats the frame).
    """

    __slots__ = ("line",)
    line: str | None


def _channel_field(channel: object) -> str:
    if channel is None:
        channel = DEFAULT_CHANNEL
    if isinstance(channel, int) or (isinstance(channel, str) and channel.isdigit()):
        return f"can{channel}"
    return f"{channel}"


class CandumpWriter:
    """A candump ``-L`` log being written in blocks; python-can's ``Listener`` interface.

    Parameters
    ----------
    path : Path
        The log; an existing file is replaced. Written in the locale's preferred
        encoding, as python-can writes it.

    Raises
    ------
    OSError
        If the file cannot be created.
    """

    def __init__(self, path: Path) -> None:
        self._file = path.open("w", encoding=locale.getpreferredencoding(False))
        self._lines: list[str] = []
        self._floor: float | None = None
        self._channels: dict[object, str] = {}

    def on_message_received(self, msg: can.Message) -> None:
        """Format one frame; written with the next block.

        Raises
        ------
        OSError
            If writing a block fails (a full disk).
        """
        timestamp = msg.timestamp
        floor = self._floor
        if floor is None:
            floor = self._floor = timestamp or 0.0
        if timestamp is None or timestamp < floor:
            timestamp = floor
        channel = self._channel(msg.channel)
        if msg.is_error_frame:
            ident, eol = _ERROR_ID, "\n"
        else:
            ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
            eol = " R\n" if msg.is_rx else " T\n"
        # Remote and FD apply to error frames too, as in python-can.
        if msg.is_remote_frame:
            line = f"({timestamp:f}) {channel} {ident}#R{eol}"
        elif msg.is_fd:
            flags = (CANFD_BRS if msg.bitrate_switch else 0) | (CANFD_ESI if msg.error_state_indicator else 0)
            line = f"({timestamp:f}) {channel} {ident}##{flags:X}{msg.data.hex().upper()}{eol}"
        else:
            line = f"({timestamp:f}) {channel} {ident}#{msg.data.hex().upper()}{eol}"
        lines = self._lines
        lines.append(line)
        if len(lines) >= BLOCK_LINES:
            self.flush()

    def on_messages(self, messages: Sequence[can.Message]) -> None:
        """Format each of ``messages`` as :meth:`on_message_received` does, the common frame inline.

        A :class:`CandumpLine` with its ``line``, stamped at or after the floor, is written
        as that line (the same bytes, not formatted again).

        Raises
        ------
        OSError
            If writing a block fails (a full disk).
        """
        if not messages:
            return
        floor = self._floor
        if floor is None:
            floor = self._floor = messages[0].timestamp or 0.0
        lines = self._lines
        channels = self._channels
        for msg in messages:
            # A replay's input frames: their own lines, unless the floor restamps them.
            if type(msg) is CandumpLine and (line := msg.line) is not None and msg.timestamp >= floor:
                lines.append(line)
                continue
            if msg.is_error_frame or msg.is_remote_frame or msg.is_fd or msg.is_extended_id:
                self.on_message_received(msg)
                continue
            timestamp = msg.timestamp
            if timestamp is None or timestamp < floor:
                timestamp = floor
            channel = msg.channel
            try:
                field = channels[channel]
            except (KeyError, TypeError):
                field = self._channel(channel)
            lines.append(
                f"({timestamp:f}) {field} {msg.arbitration_id:03X}#{msg.data.hex().upper()}"
                f"{' R' if msg.is_rx else ' T'}\n"
            )
        if len(lines) >= BLOCK_LINES:
            self.flush()

    def write_frames(
        self, stamp: float, channel: str | None, frames: Sequence[tuple[int, bytes]], is_rx: bool
    ) -> None:
        """Format ``(arbitration ID, payload)`` frames all stamped ``stamp`` on ``channel``.

        Each line is the one :meth:`on_message_received` writes of the standard-ID
        classic data frame ``can.Message(stamp, frame_id, False, False, False, channel,
        len(payload), payload, False, is_rx)``.

        Raises
        ------
        OSError
            If writing a block fails (a full disk).
        """
        if not frames:
            return
        floor = self._floor
        if floor is None:
            floor = self._floor = stamp or 0.0
        if stamp < floor:
            stamp = floor
        head = f"({stamp:f}) {self._channel(channel)} "
        eol = " R\n" if is_rx else " T\n"
        lines = self._lines
        # A loop, not a generator: two to five frames a call, once per tick of a replay.
        for frame_id, payload in frames:
            lines.append(f"{head}{frame_id:03X}#{payload.hex().upper()}{eol}")
        if len(lines) >= BLOCK_LINES:
            self.flush()

    def on_block(self, block: FrameBlock) -> None:
        """Format every frame of ``block``, as :meth:`on_message_received` formats each of its messages.

        Raises
        ------
        OSError
            If writing a block fails (a full disk).
        """
        if not len(block):
            return
        floor = self._floor
        if floor is None:
            floor = self._floor = block.stamps[0] or 0.0
        channel = self._channel(block.channel)
        hexed = block.data.hex().upper()
        width = 2 * SLOT_BYTES
        # A block's frames are standard-ID data frames, received: python-can's "R" lines.
        self._lines.extend(
            f"({stamp if stamp >= floor else floor:f}) {channel} {frame_id:03X}#{hexed[at : at + 2 * n]} R\n"
            for stamp, frame_id, n, at in zip(
                block.stamps, block.frame_ids, block.lengths, range(0, width * len(block), width), strict=True
            )
        )
        if len(self._lines) >= BLOCK_LINES:
            self.flush()

    def _channel(self, channel: object) -> str:
        try:
            return self._channels[channel]
        except KeyError:
            field = self._channels[channel] = _channel_field(channel)
            return field
        except TypeError:  # an unhashable channel object, formatted each time
            return _channel_field(channel)

    def flush(self) -> None:
        """Write the lines formatted so far.

        Raises
        ------
        OSError
            If writing fails.
        """
        if self._lines:
            self._file.write("".join(self._lines))
            self._lines.clear()

    def stop(self) -> None:
        """Write what is left and close the file (closed even if the write fails).

        Raises
        ------
        OSError
            If writing or closing fails.
        """
        try:
            self.flush()
        finally:
            self._lines.clear()
            self._file.close()
