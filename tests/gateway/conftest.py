"""Fixtures of the gateway tests: test-only estimators in the registry, and a rig frame builder."""

from __future__ import annotations

from collections.abc import Iterator, Mapping

import can
import cantools
import pytest

from dbc.codec import MessageCodec
from gateway import estimators
from gateway.estimators.base import ClutchInputs, Estimator, Source, StepOutput

#: Values (DBC units) of a quiet rig: 0.5 A, PS4 0.8 MPa, 1200/1000/600 rpm.
QUIET: Mapping[str, Mapping[str, float]] = {
    "RIG_Solenoid": {"CurrentA": 0.5, "CurrentB": 0.25},
    "RIG_PressuresA": {"PS1": 0.3, "PS2": 0.4, "PS3": 0.7, "PS4": 0.8},
    "RIG_PressuresB": {"PS1": 0.1, "PS2": 0.2, "PS3": 0.15, "PS4": 0.35},
    "RIG_Speeds": {"EngineSpeed": 1200.0, "TurbineSpeed": 1000.0, "OutputSpeed": 600.0},
}
RIG_ORDER = ("RIG_Solenoid", "RIG_PressuresA", "RIG_PressuresB", "RIG_Speeds")


class EchoPS4(Estimator):
    """Test estimator: the estimate is the clutch's PS4, with a fixed std of 1 kPa."""

    source = Source.MODEL
    requires = frozenset({"ps4"})

    def _step(self, inputs: ClutchInputs, dt: float) -> StepOutput:
        return StepOutput(inputs.ps4.value, 1e3)


class RigFrames:
    """Builds sealed rig frames with a running E2E counter per message."""

    def __init__(self, db: cantools.database.can.Database) -> None:
        self.codecs = {n: MessageCodec(db.get_message_by_name(n)) for n in RIG_ORDER}
        self.counters = dict.fromkeys(RIG_ORDER, 0)

    def frame(
        self, name: str, t: float, values: Mapping[str, float] | None = None, *, counter: int | None = None
    ) -> can.Message:
        """One frame of ``name`` at ``t``; ``counter`` overrides (and does not advance) the running one."""
        vals = dict(QUIET[name]) | dict(values or {})
        if counter is None:
            counter = self.counters[name]
            self.counters[name] = (counter + 1) % 16
        data = self.codecs[name].encode_one(vals, counter)
        return can.Message(
            timestamp=t,
            arbitration_id=self.codecs[name].frame_id,
            is_extended_id=False,
            data=data,
            channel="vcan0",
        )

    def tick(
        self, n: int, t: float, overrides: Mapping[str, Mapping[str, float]] | None = None
    ) -> list[can.Message]:
        """The frames of rig tick ``n`` (1 ms; speeds every 10th), 50 µs apart from ``t``."""
        names = [m for m in RIG_ORDER if m != "RIG_Speeds" or n % 10 == 0]
        return [self.frame(m, t + 50e-6 * (i + 1), (overrides or {}).get(m)) for i, m in enumerate(names)]


def corrupted(msg: can.Message, byte: int = 3) -> can.Message:
    """``msg`` with one data bit flipped and the CRC left as it was."""
    data = bytearray(msg.data)
    data[byte] ^= 0x01
    return can.Message(
        timestamp=msg.timestamp,
        arbitration_id=msg.arbitration_id,
        is_extended_id=False,
        data=data,
        channel=msg.channel,
    )


@pytest.fixture
def rig(db: cantools.database.can.Database) -> RigFrames:
    """A fresh frame builder (counters from 0)."""
    return RigFrames(db)


@pytest.fixture
def echo() -> Iterator[str]:
    """Register :class:`EchoPS4` as ``echo`` (both clutches) and ``echo_b`` (clutch B only)."""
    estimators.register("echo", EchoPS4, description="test: PS4 as the estimate")
    estimators.register("echo_b", EchoPS4, clutches=("B",), description="test: clutch B only")
    yield "echo"
    estimators.unregister("echo")
    estimators.unregister("echo_b")
