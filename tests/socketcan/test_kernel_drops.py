"""The kernel's receive-queue drops, as the gateway's SocketCAN bus reads them (SO_RXQ_OVFL).

See conftest.py for where this runs. A socket with the smallest receive buffer the
kernel allows is sent a burst it cannot hold while nobody reads it: every frame of the
burst is then either received or counted as dropped, exactly.
"""

from __future__ import annotations

import socket

import can

from clutch_gateway.gateway.kernel_drops import DropCountingSocketcanBus

CHANNEL = "vcan0"
BURST = 500
PROBE_ID = 0x123


def drain(bus: can.BusABC) -> list[can.Message]:
    """Every frame the socket holds."""
    out = []
    while (msg := bus.recv(timeout=0.5)) is not None:
        out.append(msg)
    return out


def test_every_frame_of_a_burst_is_received_or_counted_as_dropped() -> None:
    probe_only = [{"can_id": PROBE_ID, "can_mask": 0x7FF, "extended": False}]
    listener = DropCountingSocketcanBus(channel=CHANNEL, can_filters=probe_only)
    sender = can.Bus(interface="socketcan", channel=CHANNEL)
    try:
        # The kernel doubles and floors the value: a few dozen frames fit, not thousands.
        listener.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1)
        sent = 0
        for k in range(BURST):
            try:
                sender.send(can.Message(arbitration_id=PROBE_ID, is_extended_id=False,
                                        data=k.to_bytes(2, "little")), timeout=1.0)
                sent += 1
            except can.CanOperationError:
                pass  # vcan's own queue full (ENOBUFS): that frame never reached the listener
        received = drain(listener)
        # The kernel reports the count with the next frame it queues: once the queue has
        # room, one more frame brings the total.
        marker = can.Message(arbitration_id=PROBE_ID, is_extended_id=False, data=BURST.to_bytes(2, "little"))
        sender.send(marker, timeout=1.0)
        received += drain(listener)
        sequence = [int.from_bytes(m.data, "little") for m in received]
        assert sequence == sorted(sequence) and sequence[-1] == BURST, sequence[-5:]
        assert listener.kernel_drops > 0, "the burst fitted in the queue: nothing was tested"
        assert len(received) + listener.kernel_drops == sent + 1, (len(received), listener.kernel_drops, sent)
        assert all(m.timestamp > 0 and m.channel == CHANNEL for m in received)
    finally:
        sender.shutdown()
        listener.shutdown()
