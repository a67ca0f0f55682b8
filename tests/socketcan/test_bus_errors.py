"""Error frames on a real vcan0: the kernel delivers a frame with CAN_ERR_FLAG set to raw
sockets that ask for error frames, and the gateway daemon decodes them by class (bus-off,
error-passive, restarted), keeps running through them and reports them in its summary.

vcan has no controller, so it never goes bus-off itself: these frames are what a real
SocketCAN driver sends when its controller does, written by the test with a raw socket
as a driver writes them (a standard frame with CAN_ERR_FLAG). The restart after
``restart-ms`` is the kernel's and needs real hardware.
"""

from __future__ import annotations

import signal
import socket
import struct
import subprocess
import time
from pathlib import Path

from .conftest import Candump, Tools

CHANNEL = "vcan0"
CAN_ERR_FLAG = 0x20000000
#: ``CAN_ERR_MASK``: every error class.
CAN_ERR_MASK = 0x1FFFFFFF
#: ``CAN_RAW_ERR_FILTER`` from ``<linux/can/raw.h>``.
CAN_RAW_ERR_FILTER = 2
STATUS_ID = 0x210
#: Long enough for the gateway's imports in the emulated guest.
WAIT = 300.0
#: The error frames sent: controller error-passive (TX), bus-off, restarted.
ERRORS = ((0x004, bytes([0, 0x20, 0, 0, 0, 0, 0, 0])), (0x040, bytes(8)), (0x100, bytes(8)))


def send_error_frame(classes: int, data: bytes) -> None:
    with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as sock:
        sock.bind((CHANNEL,))
        sock.send(struct.pack("=IB3x8s", CAN_ERR_FLAG | classes, len(data), data))


def test_the_kernel_delivers_error_frames_to_raw_sockets_that_ask_for_them() -> None:
    with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as listener:
        listener.setsockopt(socket.SOL_CAN_RAW, CAN_RAW_ERR_FILTER, struct.pack("=I", CAN_ERR_MASK))
        listener.bind((CHANNEL,))
        listener.settimeout(30)
        send_error_frame(0x040, bytes(8))
        can_id, dlc = struct.unpack("=IB3x8s", listener.recv(16))[:2]
    assert can_id == CAN_ERR_FLAG | 0x040 and dlc == 8


def _status_frames(dump: Candump) -> int:
    return sum(1 for line in dump.lines() if f" {STATUS_ID:03X}#" in line)


def _wait_for_status(dump: Candump, count: int, proc: subprocess.Popen[str]) -> None:
    deadline = time.monotonic() + WAIT
    while _status_frames(dump) < count:
        assert proc.poll() is None, f"the gateway exited: {proc.communicate()}"
        assert time.monotonic() < deadline, f"fewer than {count} status frames within {WAIT} s"
        time.sleep(0.1)


def test_the_gateway_counts_bus_off_and_restart_and_keeps_running(
    candump: Candump, tools: Tools, tool_env: dict[str, str], tmp_path: Path
) -> None:
    proc = subprocess.Popen(
        [tools.clutch_gateway, "run", "--interface", "socketcan", "--channel", CHANNEL,
         "--estimator", "valve", "--rate", "100"],
        env=tool_env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        _wait_for_status(candump, 1, proc)
        for classes, data in ERRORS:
            send_error_frame(classes, data)
        # It goes on sending its status after the bus-off and the restart.
        _wait_for_status(candump, _status_frames(candump) + 3, proc)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=WAIT)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert ("CAN error frames 3 (controller 1, bus-off 1, restarted 1); bus-off 1, error-passive 1, "
            "error-warning 0; controller error-active") in out, out
    assert "error frames 3" in out
