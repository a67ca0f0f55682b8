"""Fixtures of the gateway tests: test-only estimators, and a rig frame builder.

The test estimators reach the gateway as a user's would: ``registry`` is a
:class:`~clutch_gateway.gateway.estimators.registry.Registry` of its own for the tests that pass one,
and ``echo`` puts a distribution whose entry points name them on ``sys.path`` for the
tests that go through the default registry (``replay``, the CLI). Neither changes the
gateway's table.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import can
import cantools
import pytest

from clutch_gateway.dbc.codec import MessageCodec
from clutch_gateway.gateway.config import GatewayConfig
from clutch_gateway.gateway.core import estimator_context
from clutch_gateway.gateway.estimators.base import (
    ClutchInputs,
    Estimator,
    EstimatorContext,
    Source,
    StepOutput,
)
from clutch_gateway.gateway.estimators.options import OptionTable
from clutch_gateway.gateway.estimators.registry import (
    ENTRY_POINT_GROUP,
    Registry,
    default_registry,
    spec_of_class,
)

#: Values (DBC units) of a quiet rig: 0.5 A, PS4 0.8 MPa, 1200/1000/600 rpm.
QUIET: Mapping[str, Mapping[str, float]] = {
    "RIG_Solenoid": {"CurrentA": 0.5, "CurrentB": 0.25},
    "RIG_PressuresA": {"PS1": 0.3, "PS2": 0.4, "PS3": 0.7, "PS4": 0.8},
    "RIG_PressuresB": {"PS1": 0.1, "PS2": 0.2, "PS3": 0.15, "PS4": 0.35},
    "RIG_Speeds": {"EngineSpeed": 1200.0, "TurbineSpeed": 1000.0, "OutputSpeed": 600.0},
}
RIG_ORDER = ("RIG_Solenoid", "RIG_PressuresA", "RIG_PressuresB", "RIG_Speeds")


class EchoPS4(Estimator):
    """test: PS4 as the estimate (fixed std of 1 kPa).

    Built with the gateway's config as well as with a context: the tests that hand a
    core ready instances have the config at hand, and the core would tell it as much.
    """

    source = Source.MODEL
    requires = frozenset({"ps4"})
    option_schema = OptionTable({"gain": float, "mode": str})

    def __init__(self, clutch: str, rate_hz: float, context: EstimatorContext | GatewayConfig) -> None:
        if isinstance(context, GatewayConfig):
            context = estimator_context(context, "echo")
        super().__init__(clutch, rate_hz, context)

    def _step(self, inputs: ClutchInputs, dt: float) -> StepOutput:
        return StepOutput(inputs.ps4.value, 1e3)


class EchoPS4B(EchoPS4):
    """test: clutch B only."""

    clutches = ("B",)


#: The test estimators by name, as the ``echo`` distribution's entry points give them.
TEST_ESTIMATORS: Mapping[str, type[Estimator]] = {"echo": EchoPS4, "echo_b": EchoPS4B}


def write_distribution(root: Path, name: str, entry_points: Mapping[str, str]) -> Path:
    """Write an installed-looking distribution ``name`` into ``root`` (for ``sys.path``).

    ``entry_points`` maps estimator names to ``"module:Class"`` in the group
    :data:`~clutch_gateway.gateway.estimators.registry.ENTRY_POINT_GROUP`; importlib.metadata finds
    the ``.dist-info`` folder on ``sys.path`` as it finds pip's.
    """
    info = root / f"{name}-1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 1.0\n")
    lines = "".join(f"{k} = {v}\n" for k, v in entry_points.items())
    (info / "entry_points.txt").write_text(f"[{ENTRY_POINT_GROUP}]\n{lines}")
    return root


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
def registry() -> Registry:
    """The gateway's estimators plus ``echo`` (both clutches) and ``echo_b`` (clutch B only)."""
    return default_registry().with_specs(*(spec_of_class(n, c) for n, c in TEST_ESTIMATORS.items()))


@pytest.fixture
def echo(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> str:
    """``echo`` and ``echo_b`` found by the default registry, from a distribution on ``sys.path``."""
    eps = {n: f"{c.__module__}:{c.__qualname__}" for n, c in TEST_ESTIMATORS.items()}
    monkeypatch.syspath_prepend(str(write_distribution(tmp_path_factory.mktemp("site"), "echo-test", eps)))
    return "echo"
