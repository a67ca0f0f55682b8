"""The rig's non-idealities, each switchable by name, and the driving condition it runs in.

A rig that is the estimators' own model flatters them. The emulator therefore runs, by
default, with effects a real test rig has and the TCU's nominal models leave out
(``docs/rig-realism.md``); each is on at a typical value from its parameter file and can
be switched off by name, and the empty selection, :data:`IDEAL`, is the rig as it was
before them, bit for bit (the line pressure constant, the oil at its 40 degC reference,
no drift).

The driving condition is not a non-ideality but the vehicle the rig emulates: the
nominal one of Gao et al. (IEEE TCST 18(2), 2010; 1500 kg, level road, the nominal
engine map) or their hard robustness case ``off-nominal`` (1725 kg, a 5 degree grade,
engine torque and converter capacity +15 %).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields
from types import MappingProxyType

from clutch_gateway.plant.errors import PlantError

#: Every effect the rig can switch, with what it does.
EFFECTS: Mapping[str, str] = MappingProxyType(
    {
        # The actuator's, switched through their parameters (``effect_<name>`` in
        # plant/params/hydraulics.toml; clutch_gateway.plant.hydraulics.without).
        "driver": "solenoid driver: dead time and the coil's electrical lag (measured coil current reported)",
        "hysteresis": "magnetic hysteresis of the current-to-force map",
        "overshoot": "underdamped armature stage: the pilot pressure's overshoot in a step",
        "friction": "spool friction: Coulomb, Stribeck and viscous, with presliding",
        "leakage": "laminar leakage across the spool lands",
        "temperature": "the actuator against oil temperature: viscosity, density, bulk modulus, coil",
        "air": "entrained air: effective bulk modulus falling at low pressure",
        # The rig's own, outside the actuator.
        "line": "line pressure: regulator droop under the clutches' flow demand, pump ripple at engine order",
        "friction-temperature": "clutch friction coefficient falling with oil temperature",
        "drift": "slow drift within a run: kiss point (plate wear), return-spring relaxation",
    }
)

#: The effects through which the hydraulics depend on the oil temperature: with none of
#: them on, the rig passes the actuators the reference temperature whatever the
#: scenario's oil.
HYDRAULIC_TEMPERATURE_EFFECTS: frozenset[str] = frozenset({"temperature"})

#: The default selection: every effect on.
ALL_EFFECTS: frozenset[str] = frozenset(EFFECTS)

#: The ideal rig: no effect, today's emulator bit for bit.
IDEAL: frozenset[str] = frozenset()


def effects_without(names: Iterable[str], base: frozenset[str] = ALL_EFFECTS) -> frozenset[str]:
    """``base`` without the effects ``names``.

    Raises
    ------
    PlantError
        If a name is not one of :data:`EFFECTS`.
    """
    chosen = [n.strip() for n in names if n.strip()]
    unknown = sorted(set(chosen) - set(EFFECTS))
    if unknown:
        raise PlantError(f"unknown effect(s) {', '.join(unknown)}; effects are {', '.join(EFFECTS)}")
    return base - frozenset(chosen)


def parse_without(text: str) -> frozenset[str]:
    """Every effect but those of the comma-separated list ``text`` (``--without line,drift``)."""
    return effects_without(text.split(","))


def describe_effects(effects: frozenset[str]) -> str:
    """One line naming the effects on, for logs and summaries."""
    if not effects:
        return "ideal rig (no effects)"
    return "effects " + ", ".join(n for n in EFFECTS if n in effects)


@dataclass(frozen=True)
class DrivingCondition:
    """The vehicle the powertrain emulates, as overrides of its nominal parameters.

    Attributes
    ----------
    vehicle_mass : float or None
        Vehicle mass in kg; None keeps the parameter file's.
    grade : float
        Road grade in rad, added to the scenario's ``grade`` input.
    engine_torque_scale : float
        Factor on the engine map (1: nominal).
    converter_capacity_scale : float
        Factor on the converter's pump torque capacity 1/K^2 (1: nominal).
    """

    vehicle_mass: float | None = None
    grade: float = 0.0
    engine_torque_scale: float = 1.0
    converter_capacity_scale: float = 1.0

    def powertrain_values(self) -> dict[str, float]:
        """The powertrain parameters this condition sets (``ParameterSet.with_values``)."""
        values = {
            "engine_torque_scale": self.engine_torque_scale,
            "converter_capacity_scale": self.converter_capacity_scale,
        }
        if self.vehicle_mass is not None:
            values["vehicle_mass"] = self.vehicle_mass
        return values

    def describe(self) -> str:
        """One line for logs: what differs from the nominal vehicle."""
        parts = []
        if self.vehicle_mass is not None:
            parts.append(f"mass {self.vehicle_mass:g} kg")
        if self.grade != 0.0:
            parts.append(f"grade {math.degrees(self.grade):g} deg")
        if self.engine_torque_scale != 1.0:
            parts.append(f"engine torque x{self.engine_torque_scale:g}")
        if self.converter_capacity_scale != 1.0:
            parts.append(f"converter capacity x{self.converter_capacity_scale:g}")
        return "nominal vehicle" if not parts else ", ".join(parts)


#: The nominal vehicle of the parameter files.
NOMINAL = DrivingCondition()

#: Named driving conditions. ``off-nominal`` is the robustness case of Gao et al. (2010,
#: §IV-B): engine torque +15 % and with it the converter's capacity, vehicle mass 1500 ->
#: 1725 kg, road grade 0 -> 5 deg.
CONDITIONS: Mapping[str, DrivingCondition] = MappingProxyType(
    {
        "nominal": NOMINAL,
        "off-nominal": DrivingCondition(
            vehicle_mass=1725.0,
            grade=math.radians(5.0),
            engine_torque_scale=1.15,
            converter_capacity_scale=1.15,
        ),
    }
)

#: Keys of a condition in a scenario's ``[condition]`` table and their file units.
CONDITION_KEYS: Mapping[str, str] = MappingProxyType(
    {
        "name": "one of CONDITIONS",
        "vehicle_mass": "kg",
        "grade_deg": "degrees",
        "engine_torque_scale": "1",
        "converter_capacity_scale": "1",
    }
)


def condition(
    name: str | None = None,
    *,
    vehicle_mass: float | None = None,
    grade_deg: float | None = None,
    engine_torque_scale: float | None = None,
    converter_capacity_scale: float | None = None,
    base: DrivingCondition | None = None,
) -> DrivingCondition:
    """A driving condition: the named one (or ``base``, or nominal), with the values given replacing its own.

    Raises
    ------
    PlantError
        For an unknown name, or a value that is not finite (or a mass or scale not > 0).
    """
    if name is not None:
        if name not in CONDITIONS:
            raise PlantError(f"unknown driving condition {name!r}; known: {', '.join(CONDITIONS)}")
        start = CONDITIONS[name]
    else:
        start = base if base is not None else NOMINAL
    given = {
        "vehicle_mass": vehicle_mass,
        "grade_deg": grade_deg,
        "engine_torque_scale": engine_torque_scale,
        "converter_capacity_scale": converter_capacity_scale,
    }
    for key, value in given.items():
        if value is None:
            continue
        if not math.isfinite(value):
            raise PlantError(f"driving condition: {key} must be finite, got {value!r}")
        if key != "grade_deg" and value <= 0.0:
            raise PlantError(f"driving condition: {key} must be positive, got {value!r}")
    values = {f.name: getattr(start, f.name) for f in fields(start)}
    if vehicle_mass is not None:
        values["vehicle_mass"] = vehicle_mass
    if grade_deg is not None:
        values["grade"] = math.radians(grade_deg)
    if engine_torque_scale is not None:
        values["engine_torque_scale"] = engine_torque_scale
    if converter_capacity_scale is not None:
        values["converter_capacity_scale"] = converter_capacity_scale
    return DrivingCondition(**values)


#: Environment variables of the rig's options, below the command line and above a scenario's TOML.
ENV_IDEAL = "CLUTCH_PLANT_IDEAL"
ENV_WITHOUT = "CLUTCH_PLANT_WITHOUT"
ENV_CONDITION = "CLUTCH_PLANT_CONDITION"
ENV_VALUES: Mapping[str, str] = MappingProxyType(
    {
        "vehicle_mass": "CLUTCH_PLANT_VEHICLE_MASS",
        "grade_deg": "CLUTCH_PLANT_GRADE",
        "engine_torque_scale": "CLUTCH_PLANT_ENGINE_TORQUE_SCALE",
    }
)

_TRUE = frozenset({"1", "true", "yes", "on"})
_FALSE = frozenset({"0", "false", "no", "off", ""})


def _env_flag(env: Mapping[str, str], key: str) -> bool:
    raw = env.get(key, "").strip().lower()
    if raw in _TRUE:
        return True
    if raw in _FALSE:
        return False
    raise PlantError(f"{key}={env[key]!r}: expected 1/0, true/false, yes/no or on/off")


def _env_float(env: Mapping[str, str], key: str) -> float | None:
    raw = env.get(key, "").strip()
    if not raw:
        return None
    try:
        return float(raw)
    except ValueError:
        raise PlantError(f"{key}={env[key]!r}: not a number") from None


def resolve_effects(
    env: Mapping[str, str], *, ideal: bool = False, without: str | None = None
) -> frozenset[str]:
    """The effects chosen: ``--ideal`` or ``--without`` if given, else the environment's, else all.

    Raises
    ------
    PlantError
        For both ``ideal`` and ``without``, an unknown effect, or an unreadable variable.
    """
    if ideal and without is not None:
        raise PlantError(
            "--ideal and --without exclude each other: the ideal rig has no effects to leave out"
        )
    if ideal:
        return IDEAL
    if without is not None:
        return parse_without(without)
    env_ideal = _env_flag(env, ENV_IDEAL)
    env_without = env.get(ENV_WITHOUT, "").strip()
    if env_ideal and env_without:
        raise PlantError(f"{ENV_IDEAL} and {ENV_WITHOUT} exclude each other")
    if env_ideal:
        return IDEAL
    try:
        return parse_without(env_without)
    except PlantError as err:
        raise PlantError(f"{ENV_WITHOUT}: {err}") from err


def resolve_condition(
    base: DrivingCondition,
    env: Mapping[str, str],
    *,
    name: str | None = None,
    vehicle_mass: float | None = None,
    grade_deg: float | None = None,
    engine_torque_scale: float | None = None,
) -> DrivingCondition:
    """The driving condition: the scenario's ``base``, then the environment's, then the command line's.

    A condition name replaces what came before it; a value replaces that value only.
    """
    cond = base
    env_name = env.get(ENV_CONDITION, "").strip() or None
    env_values = {k: _env_float(env, var) for k, var in ENV_VALUES.items()}
    try:
        cond = condition(env_name, base=cond, **env_values)
    except PlantError as err:
        raise PlantError(f"environment ({ENV_CONDITION}, CLUTCH_PLANT_*): {err}") from err
    return condition(
        name,
        base=cond,
        vehicle_mass=vehicle_mass,
        grade_deg=grade_deg,
        engine_torque_scale=engine_torque_scale,
    )
