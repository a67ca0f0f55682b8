"""SocketCAN reception that also reads the kernel's count of frames it dropped.

When a raw CAN socket's receive queue is full, the kernel drops the frames that do not
fit and counts them. With ``SO_RXQ_OVFL`` set it attaches the socket's running count to
each frame it queues afterwards. python-can's SocketCAN reader asks for the timestamp
alone (its ``capture_message`` asserts a single control message), so this bus reads the
frame itself with room for both, hands python-can the timestamp as it expects, and keeps
the count.
"""

from __future__ import annotations

import select
import socket
import sys
from typing import Any

import can
from can.interfaces.socketcan import SocketcanBus
from can.interfaces.socketcan.socketcan import capture_message

#: ``SO_RXQ_OVFL`` from ``<asm-generic/socket.h>``; Python's socket module lacks it.
SO_RXQ_OVFL = 40
#: The count is a ``__u32`` in host byte order.
_DROPS_SPACE = socket.CMSG_SPACE(4)


class _DropCountingSocket:
    """The bus's socket as :func:`capture_message` reads it, minus the drop count."""

    def __init__(self, sock: socket.socket) -> None:
        self._sock = sock
        self.drops = 0

    def recvmsg(self, bufsize: int, ancbufsize: int) -> tuple[bytes, list[tuple[int, int, bytes]], int, Any]:
        data, ancillary, flags, address = self._sock.recvmsg(bufsize, ancbufsize + _DROPS_SPACE)
        kept = []
        for item in ancillary:
            level, kind, payload = item
            if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL:
                self.drops = int.from_bytes(payload[:4], sys.byteorder)
            else:
                kept.append(item)
        return data, kept, flags, address


class DropCountingSocketcanBus(SocketcanBus):
    """python-can's SocketCAN bus, with :attr:`kernel_drops` read from ``SO_RXQ_OVFL``.

    Takes the arguments of :class:`can.interfaces.socketcan.SocketcanBus`.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.socket.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
        self._counting = _DropCountingSocket(self.socket)

    @property
    def kernel_drops(self) -> int:
        """Frames the kernel dropped for this socket since it was opened, as of the last
        frame received (the kernel reports the count with the frames that follow a drop)."""
        return self._counting.drops

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            ready, _, _ = select.select([self.socket], [], [], timeout)
        except OSError as error:
            raise can.CanOperationError(f"Failed to receive: {error.strerror}", error.errno) from error
        if not ready:
            return None, self._is_filtered
        msg = capture_message(self._counting, self.channel == "")  # type: ignore[arg-type]
        if msg is not None and not msg.channel and self.channel:
            msg.channel = self.channel
        return msg, self._is_filtered
