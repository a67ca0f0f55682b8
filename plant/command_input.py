"""The rig's HIL command receiver: ``TCU_SolenoidCommand`` -> the solenoid currents it applies.

In HIL mode (``clutch-plant run --command bus``, the demo's closed loop) the rig takes the
solenoid currents of both clutches from the TCU's ``TCU_SolenoidCommand`` instead of its
scenario. Like a valve driver's input stage it applies a command only while it can trust
it:

* a frame of the wrong length, or whose E2E Profile 2 CRC fails, is discarded and
  counted (``malformed``, ``crc_errors``);
* a frame whose counter repeats the last accepted one is a frozen sender: discarded and
  counted (``repeated``); a counter that jumps (frames lost) is counted
  (``counter_jumps``) and the frame applied, it is fresh;
* the last accepted command holds while it is at most ``timeout_cycles`` cycles of the
  DBC's ``GenMsgCycleTime`` old (3 ms by default); older, or before the first one, the
  rig is in its **safe state**: 0 A on both valves, which vent the clutches.

So the rig drives 0 A at the latest ``(timeout_cycles + 1)`` ticks after the last valid
frame it received (4 ms at 1 kHz), whatever arrives in between, and returns to the
command with the first valid frame after it. Each entry into the safe state after a
command was applied is counted (``timeouts``), and so is every tick spent in it
(``safe_ticks``).

Pure logic on a time it is given: :meth:`CommandInput.on_frame` takes the time the frame
was received (the rig's loop stamps what it drains with the tick it drains it for),
:meth:`CommandInput.currents` the tick's time.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import can
import numpy as np
from cantools.database.can import Database
from numpy.typing import NDArray

from clutch_gateway.dbc.codec import MessageCodec
from clutch_gateway.dbc.e2e import COUNTER_MODULO, counter_of, crc_ok, data_id
from clutch_gateway.plant.errors import PlantError
from clutch_gateway.plant.scenario import INPUT_RANGES

#: The command message of the contract.
COMMAND_MESSAGE = "TCU_SolenoidCommand"
#: A command older than this many of its cycles is stale.
DEFAULT_TIMEOUT_CYCLES = 3
#: Slack on the age comparison, s: frame and tick times are sums of float ticks.
_TIME_TOLERANCE = 1e-9


@dataclass(frozen=True)
class CommandCounts:
    """What the command receiver saw and did.

    Attributes
    ----------
    frames : int
        ``TCU_SolenoidCommand`` frames received.
    accepted : int
        Frames that passed every check (the commands applied).
    crc_errors, malformed, repeated : int
        Frames discarded: bad CRC, wrong length, counter repeated.
    counter_jumps : int
        Accepted frames whose counter skipped values (frames lost before them).
    clamped : int
        Accepted commands with a current beyond the valve driver's range (0-2 A), clamped to it.
    timeouts : int
        Times the rig fell from an applied command into the safe state.
    safe_ticks : int
        Ticks the rig spent in the safe state (0 A), the ones before the first command included.
    """

    frames: int = 0
    accepted: int = 0
    crc_errors: int = 0
    malformed: int = 0
    repeated: int = 0
    counter_jumps: int = 0
    clamped: int = 0
    timeouts: int = 0
    safe_ticks: int = 0

    def line(self) -> str:
        """One line for the rig's summary."""
        return (
            f"command frames {self.frames}, applied {self.accepted}; discarded: crc {self.crc_errors}, "
            f"malformed {self.malformed}, repeated counter {self.repeated}; counter jumps "
            f"{self.counter_jumps}, clamped {self.clamped}; safe state entered {self.timeouts} times, "
            f"{self.safe_ticks} ticks at 0 A"
        )


class CommandInput:
    """Receives ``TCU_SolenoidCommand`` and gives the currents to apply at each tick.

    Parameters
    ----------
    db : cantools Database
        The contract.
    timeout_cycles : int
        A command is applied while at most this many cycles old.

    Raises
    ------
    PlantError
        If the DBC has no usable command message or ``timeout_cycles`` is below 1.
    """

    def __init__(self, db: Database, *, timeout_cycles: int = DEFAULT_TIMEOUT_CYCLES) -> None:
        if timeout_cycles < 1:
            raise PlantError(f"command timeout must be at least 1 cycle, got {timeout_cycles}")
        try:
            message = db.get_message_by_name(COMMAND_MESSAGE)
        except KeyError as err:
            raise PlantError(f"the DBC has no {COMMAND_MESSAGE}: the rig cannot take commands") from err
        if not message.cycle_time:
            raise PlantError(f"{COMMAND_MESSAGE}: the DBC gives no cycle time")
        self.codec = MessageCodec(message)
        self.frame_id = message.frame_id
        self.length = message.length
        self.data_id = data_id(message)
        self.period = message.cycle_time * 1e-3
        #: Age beyond which the command is stale, s.
        self.timeout = timeout_cycles * self.period
        names = self.codec.signal_names
        self._index = (names.index("CurrentCmdA"), names.index("CurrentCmdB"))
        self._command = (0.0, 0.0)
        self._received: float | None = None
        self._counter: int | None = None
        self._applying = False
        self._n = dict.fromkeys(
            (
                "frames",
                "accepted",
                "crc_errors",
                "malformed",
                "repeated",
                "counter_jumps",
                "clamped",
                "timeouts",
                "safe_ticks",
            ),
            0,
        )

    def on_frame(self, msg: can.Message, now: float) -> bool:
        """Take a frame received at ``now`` (s); True if it is a command that was accepted.

        Frames of other messages, error, remote and extended frames are ignored (False).
        """
        if (
            msg.arbitration_id != self.frame_id
            or msg.is_extended_id
            or msg.is_error_frame
            or msg.is_remote_frame
        ):
            return False
        n = self._n
        n["frames"] += 1
        data = bytes(msg.data)
        if len(data) != self.length:
            n["malformed"] += 1
            return False
        if not crc_ok(data, self.data_id):
            n["crc_errors"] += 1
            return False
        counter = counter_of(data)
        if self._counter is not None:
            step = (counter - self._counter) % COUNTER_MODULO
            if step == 0:
                n["repeated"] += 1
                return False
            if step != 1:
                n["counter_jumps"] += 1
        values = self.codec.decode_one(data)
        a, b = (float(values[i]) for i in self._index)
        lo, hi = INPUT_RANGES["current_a"]
        if not (lo <= a <= hi and lo <= b <= hi):
            n["clamped"] += 1
            a, b = min(max(a, lo), hi), min(max(b, lo), hi)
        self._command = (a, b)
        self._counter = counter
        self._received = now
        n["accepted"] += 1
        return True

    def fresh(self, now: float) -> bool:
        """Whether a command is applied at ``now`` (s): one was accepted at most :attr:`timeout` ago."""
        return self._received is not None and now - self._received <= self.timeout + _TIME_TOLERANCE

    def currents(self, now: float) -> tuple[float, float]:
        """The currents (A) of clutches A and B to apply over the tick at ``now`` (s).

        0 A on both in the safe state, whose entries and ticks it counts.
        """
        if self.fresh(now):
            self._applying = True
            return self._command
        n = self._n
        if self._applying:
            n["timeouts"] += 1
            self._applying = False
        n["safe_ticks"] += 1
        return (0.0, 0.0)

    def currents_at(self, times: NDArray[np.floating[Any]]) -> NDArray[np.float64]:
        """:meth:`currents` at each of ``times`` (s), in order: shape ``(len(times), 2)``."""
        out = np.empty((len(times), 2))
        for k, t in enumerate(times):
            out[k] = self.currents(float(t))
        return out

    def counts(self) -> CommandCounts:
        """The counts so far."""
        return CommandCounts(**self._n)
