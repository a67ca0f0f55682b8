"""The powertrain of the rig (plant/powertrain.py): idle, gear ratios, clutches, converter, accuracy, shift.

Run as a script to print the calibration figures of ``docs/calibration.md`` (section
Powertrain): ``.venv/bin/python tests/plant/test_powertrain.py``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import cache
from importlib import resources

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from clutch_gateway.calib.parameters import ParameterError, parse_parameters
from clutch_gateway.plant import hydraulics, powertrain
from clutch_gateway.plant.parameters import MODELS, default_parameters
from clutch_gateway.plant.scenario import COMMAND_PERIOD, INPUT_NAMES, load_scenario

RPM = 30.0 / math.pi
STEPS = round(COMMAND_PERIOD / powertrain.DEFAULT_STEP)
#: Hydraulic steps per powertrain step: the pack forces are renewed every powertrain step.
HYDRAULIC_STEPS = round(powertrain.DEFAULT_STEP / hydraulics.DEFAULT_STEP)
#: Like the rig, the actuators settle at the first command before t = 0, s.
SETTLE = 1.0


@pytest.fixture(scope="module")
def p() -> np.ndarray:
    return powertrain.pack(default_parameters("powertrain"))


def _inputs(
    force_a: float = 0.0, force_b: float = 0.0, throttle: float = 0.0, brake: float = 0.0, grade: float = 0.0
) -> np.ndarray:
    return np.array([force_a, force_b, throttle, brake, grade])


def _full_pack_force() -> float:
    """Pack force at line pressure, p_s A_c - F_r0, from the hydraulics parameter file (N)."""
    hp = default_parameters("hydraulics")
    return hp.scalar("line_pressure") * hp.scalar("piston_area") - hp.scalar("return_spring_preload")


def _settle(p: np.ndarray, y: np.ndarray, u: np.ndarray, seconds: float) -> np.ndarray:
    return powertrain.advance(y, u, p, powertrain.DEFAULT_STEP, round(seconds / powertrain.DEFAULT_STEP))


@dataclass(frozen=True)
class Run:
    """A scenario driven through two hydraulic actuators and the powertrain, sampled every 1 ms."""

    t: np.ndarray
    y: np.ndarray  # powertrain states
    u: np.ndarray  # powertrain inputs
    slip: np.ndarray  # (s_A, s_B), rad/s
    torque: np.ndarray  # (T_A, T_B), N m
    phases: dict[str, tuple[float, float]]


@cache
def _drive(name: str) -> Run:
    """Run shipped scenario ``name``: each clutch has its own actuator state fed by its current."""
    sc = load_scenario(name)
    # The shift's phases were calibrated on the ideal actuator (docs/calibration.md); the
    # shipped rig's valve non-idealities move them (tests/plant/test_valve_realism.py).
    hp = hydraulics.pack(hydraulics.ideal(default_parameters("hydraulics")))
    pp = powertrain.pack(default_parameters("powertrain"))
    n = round(sc.duration / COMMAND_PERIOD)
    cmd = sc.commands(n)
    ia, ib = INPUT_NAMES.index("current_a"), INPUT_NAMES.index("current_b")
    settle = round(SETTLE / hydraulics.DEFAULT_STEP)
    xa, xb = (
        hydraulics.advance(hydraulics.initial_state(hp), cmd[0, j], hp, hydraulics.DEFAULT_STEP, settle)
        for j in (ia, ib)
    )
    y = powertrain.initial_state(pp, sc.vehicle_speed, sc.gear)
    ys, us, slips, torques = (np.empty((n, k)) for k in (6, 5, 2, 2))
    u = np.zeros(5)
    for k in range(n):
        u[2:] = cmd[k, 2:5]
        for _ in range(STEPS):
            xa = hydraulics.advance(xa, cmd[k, ia], hp, hydraulics.DEFAULT_STEP, HYDRAULIC_STEPS)
            xb = hydraulics.advance(xb, cmd[k, ib], hp, hydraulics.DEFAULT_STEP, HYDRAULIC_STEPS)
            u[0], u[1] = hydraulics.pack_force(xa, hp), hydraulics.pack_force(xb, hp)
            y = powertrain.advance(y, u, pp, powertrain.DEFAULT_STEP, 1)
        ys[k], us[k] = y, u
        slips[k] = powertrain.clutch_slips(y, pp)
        torques[k] = powertrain.clutch_torques(y, u, pp)
    t = (np.arange(n) + 1) * COMMAND_PERIOD
    return Run(t, ys, us, slips, torques, dict(sc.phases))


@dataclass(frozen=True)
class ShiftMarks:
    """Measured events of the 1->2 upshift (s) and its figures of merit."""

    inertia_start: float  # turbine leaves the 1st-gear ratio by 1 %
    lock: float  # |s_B| first below 1 rpm after the inertia phase began
    ratio_before: float
    ratio_after: float
    slip_after_lock: float  # max |s_B| after lock-up, rpm
    slip_locked: float  # max |s_B| once B is at line pressure (last second), rpm
    flare: float  # max turbine speed above the 1st-gear synchronous speed, rpm
    engine_drop: float  # engine speed at torque-phase start minus at lock-up, rpm
    engine_min: float  # lowest engine speed during the shift, rpm


def _shift_marks(run: Run, i1: float) -> ShiftMarks:
    t, y = run.t, run.y
    w_t, w_c = y[:, 1], y[:, 2]
    ratio = w_t / np.maximum(w_c, 1e-6)
    t_fill = run.phases["fill_b"][0]
    shifting = t > t_fill
    inertia = t[np.argmax(shifting & (ratio < 0.99 * i1))]
    slip_b = np.abs(run.slip[:, 1]) * RPM
    k_lock = int(np.argmax((t > inertia) & (slip_b < 1.0)))
    window = shifting & (t < t[k_lock])
    k_torque = np.argmin(np.abs(t - run.phases["torque"][0]))
    return ShiftMarks(
        inertia_start=float(inertia),
        lock=float(t[k_lock]),
        ratio_before=float(ratio[np.argmin(np.abs(t - t_fill))]),
        ratio_after=float(ratio[-1]),
        slip_after_lock=float(slip_b[k_lock:].max()),
        slip_locked=float(slip_b[t > t[-1] - 1.0].max()),
        flare=float(np.max((w_t - i1 * w_c)[window]) * RPM),
        engine_drop=float((y[k_torque, 0] - y[k_lock, 0]) * RPM),
        engine_min=float(y[window, 0].min() * RPM),
    )


# --- parameters ---------------------------------------------------------------------------


def _edited(old: str, new: str) -> str:
    """The shipped parameter file with its first ``old`` replaced by ``new``."""
    src = (resources.files("clutch_gateway.plant") / "params" / "powertrain.toml").read_text(encoding="utf-8")
    assert old in src
    return src.replace(old, new, 1)


def test_pack_rejects_another_models_parameters() -> None:
    with pytest.raises(ParameterError, match="not 'powertrain'"):
        powertrain.pack(default_parameters("hydraulics"))


def test_pack_rejects_an_engine_map_of_the_wrong_shape() -> None:
    text = _edited("value = [\n    -22.8,", "value = [\n")
    with pytest.raises(ParameterError, match="engine_map_torque needs 10 x 11"):
        powertrain.pack(parse_parameters(text, "edited", MODELS))


def test_pack_rejects_a_speed_ratio_axis_that_does_not_increase() -> None:
    text = _edited("0.0, 0.01, 0.02", "0.0, 0.02, 0.01")
    with pytest.raises(ParameterError, match="tc_speed_ratio must increase"):
        powertrain.pack(parse_parameters(text, "edited", MODELS))


# --- engine and converter -----------------------------------------------------------------


def test_engine_idles_at_750_to_800_rpm_in_neutral_and_in_gear_at_rest(p: np.ndarray) -> None:
    neutral = _settle(p, powertrain.initial_state(p, 0.0, 0), _inputs(brake=3000.0), 2.0)
    drive = _settle(p, powertrain.initial_state(p, 0.0, 1), _inputs(_full_pack_force(), brake=3000.0), 2.0)
    assert 750.0 <= neutral[0] * RPM <= 800.0
    assert 750.0 <= drive[0] * RPM <= 800.0
    # In gear the stalled converter loads the idling engine, so the governor droops further.
    assert drive[0] < neutral[0]
    assert abs(drive[1]) * RPM < 1.0


def test_initial_state_balances_the_engine_at_zero_throttle(p: np.ndarray) -> None:
    for speed, gear in ((0.0, 0), (0.0, 1), (8.0, 1), (15.0, 2)):
        y = powertrain.initial_state(p, speed, gear)
        force = _full_pack_force()
        u = _inputs(force if gear == 1 else 0.0, force if gear == 2 else 0.0)
        assert powertrain.rhs(y, u, p)[0] == pytest.approx(0.0, abs=1e-6)
        assert y[4] * default_parameters("powertrain").scalar("wheel_radius") == pytest.approx(speed)


def test_initial_state_refuses_a_gear_the_box_does_not_have(p: np.ndarray) -> None:
    with pytest.raises(ParameterError, match="gear"):
        powertrain.initial_state(p, 0.0, 3)


def test_converter_torque_is_continuous_through_coupling_and_reverses_in_coast(p: np.ndarray) -> None:
    w_e = 200.0
    below = powertrain.converter_torques(w_e, w_e * (1.0 - 1e-6), p)
    above = powertrain.converter_torques(w_e, w_e * (1.0 + 1e-6), p)
    assert max(map(abs, below + above)) < 1e-3
    pump, turbine = powertrain.converter_torques(w_e, 1.08 * w_e, p)
    assert pump < 0.0 and turbine < 0.0
    # At stall the converter multiplies torque by t(0) = 2 (ADVISOR TX_AUTO4).
    pump, turbine = powertrain.converter_torques(w_e, 0.0, p)
    assert turbine == pytest.approx(2.0 * pump)


# --- clutches and gears -------------------------------------------------------------------


def test_clutch_torque_follows_slip_sign_and_pack_force(p: np.ndarray) -> None:
    rho = powertrain.gear_ratio(p, 1) - 1.0
    y = powertrain.initial_state(p, 10.0, 2)
    y[1] += 20.0  # ring 20 rad/s ahead of the carrier
    s_a, s_b = powertrain.clutch_slips(y, p)
    assert s_b == pytest.approx(20.0)
    assert s_a == pytest.approx(((1.0 + rho) * y[2] - y[1]) / rho)  # rho w_s + w_r = (1 + rho) w_c
    assert powertrain.clutch_torques(y, _inputs(), p) == (0.0, 0.0)
    for sign in (1.0, -1.0):
        y[1] = y[2] + sign * 20.0
        t_a, t_b = powertrain.clutch_torques(y, _inputs(5000.0, 5000.0), p)
        s_a, s_b = powertrain.clutch_slips(y, p)
        assert np.sign(t_a) == np.sign(s_a) and np.sign(t_b) == np.sign(s_b) == sign
        # Far out of the regularisation band the friction torque is mu(|s|) z R F.
        assert abs(t_b) == pytest.approx(0.122 * 4 * 0.09 * 5000.0, rel=1e-6)


def test_clutch_capacities_are_1_5_to_3_times_their_worst_torque(p: np.ndarray) -> None:
    """At line pressure each clutch holds its full-throttle stall torque with margin.

    Stall: turbine torque t(0) T_p at the engine speed where full-throttle torque meets
    the pump torque (the converter's stall speed). A reacts rho T_t, B carries T_t.
    """
    w = np.linspace(100.0, 400.0, 3001)
    pump = np.array([powertrain.converter_torques(x, 0.0, p)[0] for x in w])
    net = np.array([powertrain.engine_torque(1.0, x, p) for x in w]) - pump
    w_stall = w[np.argmax(net < 0.0)]
    t_t = powertrain.converter_torques(w_stall, 0.0, p)[1]
    rho = powertrain.gear_ratio(p, 1) - 1.0
    ps = default_parameters("powertrain")
    static = ps.table("clutch_friction_coefficient")[0] * _full_pack_force()
    cap_a = static * ps.scalar("clutch_a_surfaces") * ps.scalar("clutch_a_mean_radius")
    cap_b = static * ps.scalar("clutch_b_surfaces") * ps.scalar("clutch_b_mean_radius")
    assert 1.5 <= cap_a / (rho * t_t) <= 3.0
    assert 1.5 <= cap_b / t_t <= 3.0


@pytest.mark.parametrize(("gear", "speed", "throttle"), [(1, 5.0, 0.35), (2, 15.0, 0.5), (2, 20.0, 0.0)])
def test_a_held_gear_ties_turbine_to_output_with_sub_rpm_slip(
    p: np.ndarray, gear: int, speed: float, throttle: float
) -> None:
    force = _full_pack_force()
    u = _inputs(force if gear == 1 else 0.0, force if gear == 2 else 0.0, throttle)
    y = _settle(p, powertrain.initial_state(p, speed, gear), u, 1.0)
    _, w_t, w_o = powertrain.sensor_speeds(y, p)
    assert w_t / w_o == pytest.approx(powertrain.gear_ratio(p, gear), rel=1e-3)
    held = powertrain.clutch_slips(y, p)[gear - 1]
    assert abs(held) * RPM < 1.0


def test_neutral_transmits_no_torque_and_the_rev_limiter_holds_the_free_engine(p: np.ndarray) -> None:
    y = _settle(p, powertrain.initial_state(p, 10.0, 0), _inputs(throttle=1.0), 2.0)
    assert abs(powertrain.shaft_torque(y, p)) < 5.0
    assert y[5] < 10.0  # road load alone decelerates the car
    limit = default_parameters("powertrain").scalar("engine_speed_limit")
    assert 0.9 * limit < y[0] < limit


# --- integration accuracy -----------------------------------------------------------------


def test_fixed_step_launch_matches_radau_within_0_1_rpm(p: np.ndarray) -> None:
    """Launch in 1st gear at 35 % throttle from drive idle: ROS2 at DEFAULT_STEP vs Radau (rtol 1e-9)."""
    force = _full_pack_force()
    y0 = _settle(p, powertrain.initial_state(p, 0.0, 1), _inputs(force, brake=3000.0), 0.5)
    u = _inputs(force, throttle=0.35)
    seconds = 2.0
    scale = powertrain.STATE_SCALE
    ref = solve_ivp(
        lambda _t, y: powertrain.rhs(y, u, p),
        (0.0, seconds),
        y0,
        method="Radau",
        rtol=1e-9,
        atol=1e-9 * scale,
        dense_output=True,
    )
    assert ref.success
    ticks = round(seconds / COMMAND_PERIOD)
    y = y0
    worst = np.zeros(6)
    for k in range(1, ticks + 1):
        y = powertrain.advance(y, u, p, powertrain.DEFAULT_STEP, STEPS)
        worst = np.maximum(worst, np.abs(y - ref.sol(k * COMMAND_PERIOD)))
    assert y[5] > 1.0  # the car did launch
    assert np.all(worst[[0, 1, 2]] * RPM < 0.1)


# --- scenarios through the hydraulics -----------------------------------------------------


@pytest.mark.slow
def test_shift_1_2_has_torque_and_inertia_phases_and_locks_b(p: np.ndarray) -> None:
    run = _drive("shift-1-2")
    i1 = powertrain.gear_ratio(p, 1)
    marks = _shift_marks(run, i1)
    t = run.t
    assert marks.ratio_before == pytest.approx(i1, rel=1e-3)
    assert marks.ratio_after == pytest.approx(1.0, abs=1e-3)
    # Torque phase: B takes over torque while the turbine stays on the 1st-gear ratio.
    t0, t1 = run.phases["torque"]
    in_torque = (t > t0) & (t < t1 - 0.01)
    assert np.all(np.abs(run.y[in_torque, 1] / run.y[in_torque, 2] / i1 - 1.0) < 0.005)
    assert run.torque[in_torque, 1].max() > 0.7 * run.torque[(t > t1) & (t < marks.lock), 1].mean()
    # Inertia phase and lock-up where the scenario documents them (40 ms tolerance).
    assert marks.inertia_start == pytest.approx(run.phases["inertia"][0], abs=0.04)
    assert marks.lock == pytest.approx(run.phases["locked"][0], abs=0.04)
    assert marks.slip_after_lock < 1.0  # B does not slip again
    assert marks.slip_locked < 0.1
    # No flare above the 1st-gear synchronous speed, no tie-up dragging the engine down.
    assert marks.flare < 50.0
    assert marks.engine_min > 0.8 * run.y[np.argmin(np.abs(t - t0)), 0] * RPM


@pytest.mark.slow
@pytest.mark.parametrize("name", ["step", "sine"])
def test_rig_tests_engage_a_with_the_output_held_and_the_engine_idling(name: str) -> None:
    run = _drive(name)
    assert np.abs(run.y[:, 5]).max() < 0.01  # the brake holds the car
    assert run.y[:, 0].min() * RPM > 700.0
    assert run.y[:, 0].max() * RPM < 850.0
    # A stalls the free turbine against the held carrier: near zero on average while engaged.
    engaged = run.u[:, 0] > 0.9 * run.u[:, 0].max()
    assert abs(run.y[engaged, 1].mean()) * RPM < 20.0
    assert run.y[0, 1] * RPM > 700.0  # and it idled with the engine before


# --- calibration figures ------------------------------------------------------------------


def _report() -> None:
    """Print the figures quoted in docs/calibration.md, section Powertrain."""
    p = powertrain.pack(default_parameters("powertrain"))
    force = _full_pack_force()
    neutral = _settle(p, powertrain.initial_state(p, 0.0, 0), _inputs(brake=3000.0), 2.0)
    drive = _settle(p, powertrain.initial_state(p, 0.0, 1), _inputs(force, brake=3000.0), 2.0)
    print(f"idle: neutral {neutral[0] * RPM:.0f} rpm, drive (turbine stalled) {drive[0] * RPM:.0f} rpm")
    for gear, speed, thr in ((1, 5.0, 0.35), (2, 15.0, 0.5)):
        u = _inputs(force if gear == 1 else 0.0, force if gear == 2 else 0.0, thr)
        y = _settle(p, powertrain.initial_state(p, speed, gear), u, 1.0)
        s = powertrain.clutch_slips(y, p)[gear - 1]
        print(
            f"gear {gear}: turbine/output {y[1] / y[2]:.5f} (i = {powertrain.gear_ratio(p, gear):.5f}),"
            f" held-clutch slip {s * RPM:.3f} rpm"
        )

    run = _drive("shift-1-2")
    m = _shift_marks(run, powertrain.gear_ratio(p, 1))
    t = run.t
    ts = np.array([powertrain.shaft_torque(y, p) for y in run.y])
    before = ts[np.argmin(np.abs(t - run.phases["fill_b"][0]))]
    t0, t1 = run.phases["torque"]
    print(f"shift-1-2: documented phases {run.phases}")
    print(
        f"  inertia phase starts {m.inertia_start:.3f} s, B locks (|s_B| < 1 rpm) {m.lock:.3f} s,"
        f" max |s_B| after lock {m.slip_after_lock:.3f} rpm, at line pressure {m.slip_locked:.3f} rpm"
    )
    print(
        f"  ratio before {m.ratio_before:.4f}, after {m.ratio_after:.5f}; turbine flare {m.flare:.1f} rpm;"
        f" engine falls {m.engine_drop:.0f} rpm, min {m.engine_min:.0f} rpm"
    )
    dip, hump = ts[(t > t0) & (t < t1)].min(), ts[(t > t1) & (t < m.lock)].max()
    print(
        f"  shaft torque: {before:.0f} N m before, min {dip:.0f} in the torque phase,"
        f" max {hump:.0f} in the inertia phase"
    )

    y = powertrain.initial_state(p, 10.0, 1)
    u = _inputs(force, throttle=0.35)
    powertrain.advance(y, u, p, powertrain.DEFAULT_STEP, STEPS)
    for h in (1.0e-4, powertrain.DEFAULT_STEP):
        n = round(COMMAND_PERIOD / h)
        best = math.inf
        for _ in range(3):
            start = time.perf_counter()
            for _ in range(1000):
                y = powertrain.advance(y, u, p, h, n)
            best = min(best, time.perf_counter() - start)
        print(f"advance, h = {h:g} s: {best * 1e3:.1f} ms per simulated second in 1 ms chunks")

    y0 = _settle(p, powertrain.initial_state(p, 0.0, 1), _inputs(force, brake=3000.0), 0.5)
    seconds = 6.0
    ref = solve_ivp(
        lambda _t, y: powertrain.rhs(y, u, p),
        (0.0, seconds),
        y0,
        method="Radau",
        rtol=1e-9,
        atol=1e-9 * powertrain.STATE_SCALE,
        dense_output=True,
    )
    for h in (1.0e-4, powertrain.DEFAULT_STEP, 5.0e-4, 1.0e-3):
        n = round(COMMAND_PERIOD / h)
        y, worst = y0, np.zeros(6)
        for k in range(1, round(seconds / COMMAND_PERIOD) + 1):
            y = powertrain.advance(y, u, p, h, n)
            worst = np.maximum(worst, np.abs(y - ref.sol(k * COMMAND_PERIOD)))
        print(
            f"launch 0-{seconds:g} s vs Radau, h = {h:g} s: max error engine {worst[0] * RPM:.4f},"
            f" turbine {worst[1] * RPM:.4f}, output {worst[2] * RPM:.4f} rpm, v {worst[5]:.1e} m/s"
        )


if __name__ == "__main__":
    _report()
