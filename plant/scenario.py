"""Scenarios: the rig's command inputs over time, as data.

A scenario is a TOML file (shipped ones in ``plant/scenarios/``; a user may pass a path
to their own)::

    [meta]
    name = "step"
    description = "Seed Fig. 11: clutch A current 0 -> 0.3 A at 1.00 s, back to 0 at 2.00 s"
    duration = 3.0                 # s

    [initial]
    vehicle_speed = 0.0            # m/s
    gear = 0                       # 0 both clutches open, 1 or 2

    [inputs.current_a]             # A
    kind = "hold"                  # "hold": piecewise constant, "linear": piecewise linear
    t = [0.0, 1.0, 2.0]
    v = [0.0, 0.3, 0.0]

    [inputs.oil_temperature_c]     # degC in the file (kelvin inside); absent: the 40 degC reference
    kind = "linear"
    t = [0.0, 60.0]
    v = [30.0, 90.0]

    [inputs.throttle]
    kind = "sine"                  # offset + amplitude * sin(2 pi frequency (t - start) + phase)
    offset = 0.2                   # inside [start, stop]; held at the edge values outside
    amplitude = 0.1
    frequency = 1.0
    phase = 0.0
    start = 0.0
    stop = 5.0

    [condition]                    # optional driving condition (clutch_gateway.plant.effects)
    name = "off-nominal"           # 1725 kg, 5 deg, engine torque +15 %; or give the values:
    vehicle_mass = 1725.0          # kg
    grade_deg = 5.0                # added to the grade input
    engine_torque_scale = 1.15
    converter_capacity_scale = 1.15

    [phases]                       # optional named windows [t0, t1] for reports
    fill_b = [7.5, 7.7]

    [[faults]]                     # optional, repeatable: see clutch_gateway.plant.fault_grammar
    kind = "drop"
    target = "RIG_PressuresA"
    start = 2.0
    duration = 0.05

The inputs are sampled on the 1 kHz command grid and held over each millisecond, as a
TCU's output stage would hold them; every input step therefore falls on a step boundary
of the integrator (the breakpoints an adaptive solver would need).
"""

from __future__ import annotations

import itertools
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from types import MappingProxyType

import numpy as np

from clutch_gateway.plant.effects import CONDITION_KEYS, NOMINAL, DrivingCondition, condition
from clutch_gateway.plant.errors import PlantError, ScenarioError
from clutch_gateway.plant.fault_grammar import Fault, FaultError, fault_from_table

#: Command inputs of the rig, in the column order of :meth:`Scenario.commands`.
INPUT_NAMES = ("current_a", "current_b", "throttle", "brake_torque", "grade", "oil_temperature")

#: Physical range of each input (SI: A, A, 1, N m, rad, K).
INPUT_RANGES: Mapping[str, tuple[float, float]] = MappingProxyType(
    {
        "current_a": (0.0, 2.0),
        "current_b": (0.0, 2.0),
        "throttle": (0.0, 1.0),
        "brake_torque": (0.0, 2.0e4),
        "grade": (-0.35, 0.35),
        "oil_temperature": (233.15, 423.15),
    }
)

#: Reference oil temperature, K: the seed's rig ran at 40 degC, and the parameter files hold
#: the values at it. A scenario without an oil-temperature input runs at it.
REFERENCE_OIL_TEMPERATURE = 313.15

#: Value of an input a scenario does not give (SI).
INPUT_DEFAULTS: Mapping[str, float] = MappingProxyType({"oil_temperature": REFERENCE_OIL_TEMPERATURE})

#: Inputs whose scenario-file key and unit are not the SI ones: file key -> (input, offset
#: added to the file's value). The oil temperature is written in degC, as a rig's gauge shows it.
FILE_INPUTS: Mapping[str, tuple[str, float]] = MappingProxyType(
    {"oil_temperature_c": ("oil_temperature", 273.15)}
)
_FILE_KEYS: Mapping[str, str] = MappingProxyType({v[0]: k for k, v in FILE_INPUTS.items()})

#: The command grid: one command sample per millisecond.
COMMAND_PERIOD = 1e-3

_SINE_KEYS = ("offset", "amplitude", "frequency", "phase", "start", "stop")


@dataclass(frozen=True)
class Signal:
    """One command input: a table (``hold``/``linear``) or a ``sine``."""

    kind: str
    t: tuple[float, ...] = ()
    v: tuple[float, ...] = ()
    sine: tuple[float, ...] = ()

    def sample(self, times: np.ndarray) -> np.ndarray:
        """Evaluate the signal at ``times`` (s)."""
        if self.kind == "sine":
            offset, amplitude, frequency, phase, start, stop = self.sine
            tc = np.clip(times, start, stop)
            return np.asarray(offset + amplitude * np.sin(2 * math.pi * frequency * (tc - start) + phase))
        t = np.asarray(self.t)
        v = np.asarray(self.v)
        if self.kind == "linear":
            return np.asarray(np.interp(times, t, v))
        # Last breakpoint at or before each time; before the first, the first value.
        idx = np.searchsorted(t, times, side="right") - 1
        return np.asarray(v[np.clip(idx, 0, len(v) - 1)])


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: inputs over time, initial condition, named phases, faults."""

    name: str
    description: str
    duration: float
    vehicle_speed: float
    gear: int
    inputs: Mapping[str, Signal]
    phases: Mapping[str, tuple[float, float]]
    origin: str
    faults: tuple[Fault, ...] = ()
    condition: DrivingCondition = NOMINAL

    def commands(self, n_ticks: int, start_tick: int = 0) -> np.ndarray:
        """Command samples for ticks ``start_tick .. start_tick + n_ticks - 1``.

        Returns
        -------
        ndarray, shape (n_ticks, len(INPUT_NAMES))
            Column ``j`` is input ``INPUT_NAMES[j]`` in SI units, held over each tick; an
            input the scenario does not give is its :data:`INPUT_DEFAULTS` value, else 0.
        """
        times = (start_tick + np.arange(n_ticks)) * COMMAND_PERIOD
        out = np.zeros((n_ticks, len(INPUT_NAMES)))
        for j, name in enumerate(INPUT_NAMES):
            sig = self.inputs.get(name)
            if sig is not None:
                lo, hi = INPUT_RANGES[name]
                offset = FILE_INPUTS[_FILE_KEYS[name]][1] if name in _FILE_KEYS else 0.0
                samples = sig.sample(times)
                out[:, j] = np.clip(samples + offset if offset else samples, lo, hi)
            elif name in INPUT_DEFAULTS:
                out[:, j] = INPUT_DEFAULTS[name]
        return out


def _float(origin: str, where: str, raw: object) -> float:
    if isinstance(raw, bool) or not isinstance(raw, int | float) or not math.isfinite(raw):
        raise ScenarioError(f"{origin}: {where} must be a finite number, got {raw!r}")
    return float(raw)


def _parse_signal(origin: str, key: str, raw: object) -> Signal:
    """The signal of the file's ``[inputs.<key>]`` table, in the file's unit of that key."""
    where = f"[inputs.{key}]"
    if not isinstance(raw, dict):
        raise ScenarioError(f"{origin}: {where} must be a table")
    kind = raw.get("kind")
    name, offset = FILE_INPUTS.get(key, (key, 0.0))
    lo, hi = (r - offset for r in INPUT_RANGES[name])
    if kind == "sine":
        unknown = raw.keys() - {"kind", *_SINE_KEYS}
        missing = set(_SINE_KEYS) - raw.keys()
        if unknown or missing:
            raise ScenarioError(
                f"{origin}: {where} sine needs exactly {', '.join(_SINE_KEYS)}"
                f" (missing {sorted(missing)}, unknown {sorted(unknown)})"
            )
        vals = tuple(_float(origin, f"{where} {k}", raw[k]) for k in _SINE_KEYS)
        offset, amplitude, frequency, _, start, stop = vals
        if frequency <= 0 or stop < start:
            raise ScenarioError(f"{origin}: {where} needs frequency > 0 and stop >= start")
        if offset - abs(amplitude) < lo - 1e-12 or offset + abs(amplitude) > hi + 1e-12:
            raise ScenarioError(f"{origin}: {where} leaves the input's range [{lo:g}, {hi:g}]")
        return Signal(kind="sine", sine=vals)
    if kind not in ("hold", "linear"):
        raise ScenarioError(f"{origin}: {where} kind must be 'hold', 'linear' or 'sine', got {kind!r}")
    unknown = raw.keys() - {"kind", "t", "v"}
    if unknown:
        raise ScenarioError(f"{origin}: {where} has unknown key(s) {', '.join(sorted(unknown))}")
    t, v = raw.get("t"), raw.get("v")
    if not isinstance(t, list) or not isinstance(v, list) or not t or len(t) != len(v):
        raise ScenarioError(f"{origin}: {where} needs lists t and v of the same, non-zero length")
    tt = tuple(_float(origin, f"{where} t", x) for x in t)
    vv = tuple(_float(origin, f"{where} v", x) for x in v)
    if any(b < a for a, b in itertools.pairwise(tt)):
        raise ScenarioError(f"{origin}: {where} times must not decrease")
    if kind == "hold" and any(b == a for a, b in itertools.pairwise(tt)):
        raise ScenarioError(f"{origin}: {where} hold times must increase strictly")
    if any(not lo <= x <= hi for x in vv):
        raise ScenarioError(f"{origin}: {where} values leave the input's range [{lo:g}, {hi:g}]")
    return Signal(kind=kind, t=tt, v=vv)


def parse_scenario(text: str, origin: str) -> Scenario:
    """Parse and validate the TOML ``text`` of a scenario named ``origin``."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{origin}: not valid TOML: {err}") from err
    unknown = doc.keys() - {"meta", "initial", "inputs", "phases", "faults", "condition"}
    if unknown:
        raise ScenarioError(f"{origin}: unknown table(s) {', '.join(sorted(unknown))}")
    meta = doc.get("meta", {})
    if not isinstance(meta.get("name"), str) or not isinstance(meta.get("description"), str):
        raise ScenarioError(f"{origin}: [meta] needs the strings name and description")
    duration = _float(origin, "[meta] duration", meta.get("duration"))
    if duration <= 0:
        raise ScenarioError(f"{origin}: [meta] duration must be positive")
    initial = doc.get("initial", {})
    vehicle_speed = _float(origin, "[initial] vehicle_speed", initial.get("vehicle_speed", 0.0))
    gear = initial.get("gear", 0)
    if gear not in (0, 1, 2) or isinstance(gear, bool):
        raise ScenarioError(f"{origin}: [initial] gear must be 0, 1 or 2, got {gear!r}")
    raw_inputs = doc.get("inputs", {})
    keys = [_FILE_KEYS.get(name, name) for name in INPUT_NAMES]
    bad = raw_inputs.keys() - set(keys)
    if bad:
        raise ScenarioError(
            f"{origin}: unknown input(s) {', '.join(sorted(bad))}; inputs are {', '.join(keys)}"
        )
    inputs = {
        FILE_INPUTS.get(key, (key, 0.0))[0]: _parse_signal(origin, key, raw)
        for key, raw in raw_inputs.items()
    }
    phases: dict[str, tuple[float, float]] = {}
    for pname, window in doc.get("phases", {}).items():
        if not isinstance(window, list) or len(window) != 2:
            raise ScenarioError(f"{origin}: [phases] {pname} must be [t0, t1]")
        t0, t1 = (_float(origin, f"[phases] {pname}", x) for x in window)
        if not 0 <= t0 < t1 <= duration:
            raise ScenarioError(f"{origin}: [phases] {pname} must satisfy 0 <= t0 < t1 <= duration")
        phases[pname] = (t0, t1)
    raw_faults = doc.get("faults", [])
    if not isinstance(raw_faults, list):
        raise ScenarioError(f"{origin}: faults must be an array of tables, [[faults]]")
    faults = []
    for i, raw in enumerate(raw_faults, start=1):
        try:
            fault = fault_from_table(raw)
        except FaultError as err:
            raise ScenarioError(f"{origin}: [[faults]] {i}: {err}") from err
        if fault.window.start >= duration:
            raise ScenarioError(f"{origin}: [[faults]] {i}: {fault} starts after the scenario ends")
        faults.append(fault)
    return Scenario(
        condition=_parse_condition(origin, doc.get("condition", {})),
        name=meta["name"],
        description=meta["description"],
        duration=duration,
        vehicle_speed=vehicle_speed,
        gear=int(gear),
        inputs=MappingProxyType(inputs),
        phases=MappingProxyType(phases),
        origin=origin,
        faults=tuple(faults),
    )


def _parse_condition(origin: str, raw: object) -> DrivingCondition:
    """The ``[condition]`` table: a named condition and/or its values (:func:`.effects.condition`)."""
    if not isinstance(raw, dict):
        raise ScenarioError(f"{origin}: [condition] must be a table")
    unknown = raw.keys() - CONDITION_KEYS.keys()
    if unknown:
        raise ScenarioError(
            f"{origin}: [condition] has unknown key(s) {', '.join(sorted(unknown))}; "
            f"keys are {', '.join(CONDITION_KEYS)}"
        )
    name = raw.get("name")
    if name is not None and not isinstance(name, str):
        raise ScenarioError(f"{origin}: [condition] name must be a string, got {name!r}")
    values = {k: _float(origin, f"[condition] {k}", v) for k, v in raw.items() if k != "name"}
    try:
        return condition(
            name,
            vehicle_mass=values.get("vehicle_mass"),
            grade_deg=values.get("grade_deg"),
            engine_torque_scale=values.get("engine_torque_scale"),
            converter_capacity_scale=values.get("converter_capacity_scale"),
        )
    except PlantError as err:
        raise ScenarioError(f"{origin}: [condition]: {err}") from err


def _shipped() -> dict[str, str]:
    folder = resources.files("clutch_gateway.plant") / "scenarios"
    return {
        entry.name.removesuffix(".toml"): entry.read_text(encoding="utf-8")
        for entry in folder.iterdir()
        if entry.name.endswith(".toml")
    }


def list_scenarios() -> list[Scenario]:
    """Every shipped scenario, sorted by name."""
    return [parse_scenario(text, f"plant/scenarios/{name}.toml") for name, text in sorted(_shipped().items())]


def load_scenario(name_or_path: str) -> Scenario:
    """A shipped scenario by name, or a scenario file by path (a name ending in ``.toml``)."""
    if name_or_path.endswith(".toml"):
        path = Path(name_or_path)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as err:
            raise ScenarioError(f"cannot read scenario file {path}: {err}") from err
        return parse_scenario(text, str(path))
    shipped = _shipped()
    if name_or_path not in shipped:
        raise ScenarioError(
            f"unknown scenario {name_or_path!r}; known: {', '.join(sorted(shipped))}"
            " (or give the path of a .toml scenario file)"
        )
    return parse_scenario(shipped[name_or_path], f"plant/scenarios/{name_or_path}.toml")
