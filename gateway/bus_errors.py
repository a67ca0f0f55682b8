"""Error frames of a CAN controller, as Linux SocketCAN reports them.

A SocketCAN driver tells its controller's troubles as *error frames*: ``can_id`` has
``CAN_ERR_FLAG`` set and its low bits name the error classes, the 8 data bytes the
details (``<linux/can/error.h>``). python-can delivers them with ``is_error_frame`` set,
the classes in ``arbitration_id``, unless the bus was opened with
``ignore_rx_error_frames``. :class:`BusErrorTracker` decodes each into counts per class
and follows the controller's fault-confinement state: error-active, warning (an error
counter at 96), error-passive (at 128), bus-off (the transmit counter past 255). It logs
every change of that state; the rest is counted.

Recovery from bus-off is the kernel's: with ``ip link set can0 type can restart-ms 100``
the driver restarts the controller after 100 ms and reports ``CAN_ERR_RESTARTED``;
without ``restart-ms`` the interface stays bus-off until ``ip link set can0 type can
restart``. The gateway goes on through it: sends fail and are counted meanwhile, inputs
time out, and everything comes back when frames flow again.
"""

from __future__ import annotations

import enum
import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import can

_log = logging.getLogger(__name__)

#: Error classes of ``can_id`` (``CAN_ERR_*`` of ``<linux/can/error.h>``) and their names.
ERROR_CLASSES: Mapping[int, str] = MappingProxyType(
    {
        0x001: "tx-timeout",
        0x002: "lost-arbitration",
        0x004: "controller",
        0x008: "protocol",
        0x010: "transceiver",
        0x020: "no-ack",
        0x040: "bus-off",
        0x080: "bus-error",
        0x100: "restarted",
        0x200: "error-counters",
    }
)
CAN_ERR_CRTL = 0x004
CAN_ERR_BUSOFF = 0x040
CAN_ERR_RESTARTED = 0x100
CAN_ERR_CNT = 0x200
#: Controller problems in data byte 1 of a ``CAN_ERR_CRTL`` frame (``CAN_ERR_CRTL_*``).
CAN_ERR_CRTL_RX_OVERFLOW = 0x01
CAN_ERR_CRTL_TX_OVERFLOW = 0x02
CAN_ERR_CRTL_RX_WARNING = 0x04
CAN_ERR_CRTL_TX_WARNING = 0x08
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40


class ControllerState(enum.Enum):
    """Fault-confinement state of the CAN controller (ISO 11898-1)."""

    ACTIVE = "error-active"
    WARNING = "error-warning"
    PASSIVE = "error-passive"
    BUS_OFF = "bus-off"


@dataclass(frozen=True)
class ErrorFrame:
    """One decoded error frame.

    Attributes
    ----------
    classes : tuple of str
        Names of the error classes it reports (:data:`ERROR_CLASSES`), in bit order.
    state : ControllerState or None
        The controller state it reports, None if it reports none.
    tx_errors, rx_errors : int or None
        The controller's transmit and receive error counters, when the driver gives them
        (``CAN_ERR_CNT``).
    rx_overflow, tx_overflow : bool
        The controller's own receive or transmit buffer overflowed.
    """

    classes: tuple[str, ...]
    state: ControllerState | None
    tx_errors: int | None = None
    rx_errors: int | None = None
    rx_overflow: bool = False
    tx_overflow: bool = False


def decode_error_frame(msg: can.Message) -> ErrorFrame:
    """Decode a SocketCAN error frame (``msg.is_error_frame``) into classes and state."""
    bits = msg.arbitration_id
    data = bytes(msg.data) + bytes(8 - min(len(msg.data), 8))
    classes = tuple(name for bit, name in ERROR_CLASSES.items() if bits & bit)
    state: ControllerState | None = None
    crtl = data[1] if bits & CAN_ERR_CRTL else 0
    if bits & CAN_ERR_BUSOFF:
        state = ControllerState.BUS_OFF
    elif crtl & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
        state = ControllerState.PASSIVE
    elif crtl & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING):
        state = ControllerState.WARNING
    elif bits & CAN_ERR_RESTARTED or crtl & CAN_ERR_CRTL_ACTIVE:
        state = ControllerState.ACTIVE
    has_counters = bool(bits & CAN_ERR_CNT)
    return ErrorFrame(
        classes,
        state,
        data[6] if has_counters else None,
        data[7] if has_counters else None,
        rx_overflow=bool(crtl & CAN_ERR_CRTL_RX_OVERFLOW),
        tx_overflow=bool(crtl & CAN_ERR_CRTL_TX_OVERFLOW),
    )


@dataclass(frozen=True)
class BusErrorCounts:
    """What the error frames told so far.

    Attributes
    ----------
    frames : int
        Error frames received.
    classes : mapping
        Error class name -> frames that reported it (every class of :data:`ERROR_CLASSES`).
    bus_off, error_passive, error_warning : int
        Times the controller entered that state.
    controller_overflows : int
        Frames reporting the controller's own receive or transmit buffer overflow.
    state : ControllerState
        The controller's state as the last frame that reported one told it
        (error-active until one does).
    tx_errors, rx_errors : int or None
        The last error counters reported.
    """

    frames: int = 0
    classes: Mapping[str, int] = field(default_factory=lambda: dict.fromkeys(ERROR_CLASSES.values(), 0))
    bus_off: int = 0
    error_passive: int = 0
    error_warning: int = 0
    controller_overflows: int = 0
    state: ControllerState = ControllerState.ACTIVE
    tx_errors: int | None = None
    rx_errors: int | None = None


class BusErrorTracker:
    """Counts error frames by class and follows the controller state, logging its changes.

    Parameters
    ----------
    channel : str, optional
        Named in the log lines.
    """

    def __init__(self, channel: str | None = None) -> None:
        self.channel = channel or "bus"
        self.frames = 0
        self.classes = dict.fromkeys(ERROR_CLASSES.values(), 0)
        self.entered = dict.fromkeys(ControllerState, 0)
        self.overflows = 0
        self.state = ControllerState.ACTIVE
        self.tx_errors: int | None = None
        self.rx_errors: int | None = None

    def on_error_frame(self, msg: can.Message, now: float) -> ErrorFrame:
        """Take one error frame received at ``now`` (s, the loop's clock)."""
        frame = decode_error_frame(msg)
        self.frames += 1
        for name in frame.classes:
            self.classes[name] += 1
        self.overflows += frame.rx_overflow or frame.tx_overflow
        if frame.tx_errors is not None:
            self.tx_errors, self.rx_errors = frame.tx_errors, frame.rx_errors
        if frame.state is not None and frame.state is not self.state:
            self.entered[frame.state] += 1
            level = logging.INFO if frame.state is ControllerState.ACTIVE else logging.WARNING
            restarted = " (controller restarted)" if "restarted" in frame.classes else ""
            _log.log(level, "%s: CAN controller %s -> %s%s at t=%.3f s; error frames so far %d",
                     self.channel, self.state.value, frame.state.value, restarted, now, self.frames)
            self.state = frame.state
        else:
            _log.debug("%s: error frame %s at t=%.3f s", self.channel, ",".join(frame.classes) or "-", now)
        return frame

    def counts(self) -> BusErrorCounts:
        """Every count so far."""
        return BusErrorCounts(
            self.frames,
            MappingProxyType(dict(self.classes)),
            self.entered[ControllerState.BUS_OFF],
            self.entered[ControllerState.PASSIVE],
            self.entered[ControllerState.WARNING],
            self.overflows,
            self.state,
            self.tx_errors,
            self.rx_errors,
        )
