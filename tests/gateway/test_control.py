"""The clutch-pressure controller: design, tracking, anti-windup, hold, off, the command frame (issue 15)."""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import cantools
import numpy as np
import pytest
from cantools.autosar.end_to_end import check_profile2_crc

from clutch_gateway.dbc.e2e import counter_of, data_id
from clutch_gateway.gateway.config import load_config
from clutch_gateway.gateway.control.controller import (
    ControlState,
    PressureController,
    StaticMap,
    build_controller,
    control_parameters,
    design,
)
from clutch_gateway.gateway.control.trajectory import Trajectory, load_trajectory, parse_trajectory
from clutch_gateway.gateway.core import GatewayCore
from clutch_gateway.gateway.errors import ConfigError
from clutch_gateway.gateway.estimators.actuator_model import default_parameters
from clutch_gateway.gateway.estimators.base import Estimate, Source, Status

from .conftest import EchoPS4

RATE = 1000.0
DT = 1.0 / RATE


def flat(pressure: float, end: float = 2.0) -> Trajectory:
    """Clutch A at ``pressure`` from 0 to ``end`` s."""
    return parse_trajectory(
        '[meta]\nname = "flat"\ndescription = "test"\n[clutch.A]\n'
        f"t = [0.0, {end}]\npressure = [{pressure}, {pressure}]\n",
        "flat.toml",
    )


def ok(p: float) -> Estimate:
    return Estimate(p, 1.0e3, Source.UKF, Status.OK)


@pytest.fixture(scope="module")
def static_map() -> StaticMap:
    return StaticMap(default_parameters("actuator"))


def test_the_static_map_and_its_inverse_agree(static_map: StaticMap) -> None:
    pressures = np.linspace(1.0e4, 1.15e6, 50)
    assert np.allclose(static_map.pressure(static_map.current(pressures)), pressures, rtol=0, atol=1e-3)
    # A_p / A_f = 2 and 0.8 MPa of pilot over 0.25 A: 6.4 MPa/A.
    assert static_map.gain == pytest.approx(2 * 0.8e6 / 0.25)


def test_the_gains_are_lambda_tuning_on_the_actuator_calibration(static_map: StaticMap) -> None:
    actuator, control = default_parameters("actuator"), control_parameters()
    g = design(static_map, actuator, control)
    tau = actuator.scalar("solenoid_time_constant")
    lam, theta = control.scalar("closed_loop_time_constant"), control.scalar("loop_delay")
    assert g.ti == tau
    assert g.kp * static_map.gain * (lam + theta) == pytest.approx(tau)
    # A slower design asks for less gain.
    slower = design(static_map, actuator, control.with_values(closed_loop_time_constant=2 * lam))
    assert slower.kp < g.kp


def _closed_loop(controller, gain_error: float, ticks: int, lag: float = 0.01):  # type: ignore[no-untyped-def]
    """A first-order actuator whose static gain is off by ``gain_error``, the estimate exact."""
    smap = StaticMap(default_parameters("actuator"))
    p, held = 0.0, 0.0
    out = []
    for k in range(ticks):
        _, _, current, _ = controller.step(k * DT, {"A": ok(p)})
        # One tick of transport delay, as on the bus.
        p += DT / lag * ((1.0 + gain_error) * float(smap.pressure(np.array(held))) - p)
        held = current
        out.append(p)
    return np.array(out)


@pytest.mark.parametrize("gain_error", [-0.1, 0.0, 0.1])
def test_feedback_removes_a_static_map_error(gain_error: float) -> None:
    controller = build_controller(flat(6.0e5), RATE, keep_history=True)
    p = _closed_loop(controller, gain_error, 1500)
    assert abs(p[-1] - 6.0e5) < 2.0e3
    assert controller.command("A")[0] is ControlState.ACTIVE


def test_without_feedback_the_map_error_stays() -> None:
    # What the integrator removes above: the feedforward alone is off by the map error.
    actuator = default_parameters("actuator")
    smap = StaticMap(actuator)
    gains = dataclasses.replace(design(smap, actuator, control_parameters()), kp=0.0)
    controller = PressureController(flat(6.0e5), RATE, gains, smap)
    p = _closed_loop(controller, 0.1, 1500)
    assert abs(p[-1] - 6.0e5) > 5.0e4


def test_anti_windup_at_the_current_limit() -> None:
    # The pressure does not rise (a fill): the output sits at the 0.3 A limit.
    controller = build_controller(flat(1.2e6), RATE, keep_history=True)
    for k in range(500):
        controller.step(k * DT, {"A": ok(0.0)})
        assert controller.command("A")[1] == controller.gains.current_max
    h = controller.history
    assert h is not None
    # No integrating into the limit: the integral stayed where it was.
    assert np.all(h.arrays("A")["integral"] == 0.0)
    # The fill ends with the pressure past the target: the output leaves the limit at once.
    controller.step(500 * DT, {"A": ok(1.25e6)})
    assert controller.command("A")[1] < controller.gains.current_max


def test_the_integral_is_bounded(static_map: StaticMap) -> None:
    # An estimate stuck below the target with the output inside its limits.
    controller = build_controller(flat(3.0e5), RATE, keep_history=True)
    for k in range(5000):
        controller.step(k * DT, {"A": ok(2.5e5)})
    h = controller.history
    assert h is not None
    assert np.max(np.abs(h.arrays("A")["integral"])) == pytest.approx(controller.gains.integral_limit)


@pytest.mark.parametrize("status", [Status.INIT, Status.DEGRADED, Status.INVALID])
def test_an_estimate_not_ok_holds_feedforward_and_the_frozen_integral(
    status: Status, static_map: StaticMap
) -> None:
    controller = build_controller(flat(5.0e5), RATE, keep_history=True)
    for k in range(300):
        controller.step(k * DT, {"A": ok(4.5e5)})
    h = controller.history
    assert h is not None
    integral = h.integral["A"][-1]
    ff = float(static_map.current(np.array(5.0e5)))
    assert integral > 0.0
    bad = Estimate(math.nan if status is not Status.DEGRADED else 1.0e5, math.nan, Source.UKF, status)
    for k in range(300, 400):
        controller.step(k * DT, {"A": bad})
        state, current, _ = controller.command("A")
        # The 0.1 MPa a degraded estimate claims is not acted on.
        assert state is ControlState.HOLD
        assert current == pytest.approx(ff + integral)
    assert h.integral["A"][-1] == integral
    controller.step(400 * DT, {"A": ok(4.5e5)})
    assert controller.command("A")[0] is ControlState.ACTIVE


def test_off_before_after_and_at_a_zero_target() -> None:
    traj = parse_trajectory(
        '[meta]\nname = "v"\ndescription = "d"\n[clutch.A]\nt = [0.0, 0.1, 0.1, 0.2, 0.2, 0.3]\n'
        "pressure = [0.0, 0.0, 4e5, 4e5, 0.0, 0.0]\n",
        "v.toml",
    )
    controller = build_controller(traj, RATE, keep_history=True)
    for k in range(400):
        controller.step(1.5 + k * DT, {"A": ok(3.0e5), "B": ok(3.0e5)})
    h = controller.history
    assert h is not None
    state = h.arrays("A")["state"]
    current = h.arrays("A")["current"]
    assert np.all(state[:100] == ControlState.OFF) and np.all(current[:100] == 0.0)
    assert np.all(state[100:200] == ControlState.ACTIVE) and np.all(current[100:200] > 0.0)
    assert np.all(state[200:] == ControlState.OFF) and np.all(current[200:] == 0.0)
    # Clutch B is not in the file: off throughout.
    assert np.all(h.arrays("B")["state"] == ControlState.OFF)


def _echo(config):  # type: ignore[no-untyped-def]
    # No frames come in: the estimates are invalid and the controller holds; the frame is what is tested.
    return {c: EchoPS4(c, RATE, config) for c in ("A", "B")}


def test_the_core_sends_no_command_without_a_controller(db: cantools.database.can.Database) -> None:
    config = load_config({"estimator": "model"})
    core = GatewayCore(db, config, estimator_instances=_echo(config))
    cmd_id = db.get_message_by_name("TCU_SolenoidCommand").frame_id
    assert core.controller is None
    for k in range(20):
        assert cmd_id not in {m.arbitration_id for m in core.tick(k * DT)}


def test_the_core_sends_the_sealed_command_each_tick(db: cantools.database.can.Database) -> None:
    config = load_config({"estimator": "model", "control": "engage-disengage"})
    core = GatewayCore(db, config, estimator_instances=_echo(config))
    msg = db.get_message_by_name("TCU_SolenoidCommand")
    assert core.controller is not None
    counters = []
    for k in range(260):
        out = core.tick(k * DT, send=k != 250)
        ids = [m.arbitration_id for m in out]
        assert ids == sorted(ids)
        if k == 250:
            # A late tick steps the controller and seals nothing.
            assert msg.frame_id not in ids
            continue
        frame = out[0]
        assert frame.arbitration_id == msg.frame_id
        assert check_profile2_crc(bytes(frame.data), data_id(msg))
        counters.append(counter_of(bytes(frame.data)))
        decoded = msg.decode(bytes(frame.data), decode_choices=False)
        state, current, _ = core.controller.command("A")
        assert decoded["ControlStateA"] == state and decoded["CurrentCmdA"] == pytest.approx(
            current, abs=5e-5
        )
        if k == 210:
            # The fast fill of A on estimates that are not ok (no frames): held on the
            # feedforward of 1.2 MPa; B off until 1.6 s.
            assert decoded["ControlStateA"] == ControlState.HOLD
            assert decoded["CurrentCmdA"] == pytest.approx(0.2531, abs=1e-4)
            assert decoded["ControlStateB"] == ControlState.OFF and decoded["CurrentCmdB"] == 0.0
    assert all((b - a) % 16 == 1 for a, b in itertools.pairwise(counters))


def test_control_follows_the_configuration_precedence(tmp_path: Path) -> None:
    own = tmp_path / "own.toml"
    own.write_text(
        '[meta]\nname = "own"\ndescription = "d"\n[clutch.B]\nt = [0.0, 1.0]\npressure = [2e5, 2e5]\n'
    )
    toml = tmp_path / "gw.toml"
    toml.write_text('control = "shift-1-2"\n')
    assert load_config({}, {}, toml).control == "shift-1-2"
    env = {"CLUTCH_GATEWAY_CONTROL": str(own)}
    assert load_config({}, env, toml).control == str(own)
    assert load_config({"control": "engage-disengage"}, env, toml).control == "engage-disengage"
    assert load_config().control is None


def test_a_bad_trajectory_fails_at_start_up_naming_where_it_came_from(tmp_path: Path) -> None:
    with pytest.raises(
        ConfigError,
        match=r"^control: trajectory 'engage': no such shipped trajectory .* "
        r"\(from environment CLUTCH_GATEWAY_CONTROL\)$",
    ):
        load_config({}, {"CLUTCH_GATEWAY_CONTROL": "engage"})


def test_the_shipped_trajectories_load() -> None:
    for name in ("engage-disengage", "shift-1-2"):
        traj = load_trajectory(name)
        assert set(traj.clutches) == {"A", "B"}
        # The on-coming clutch's fill: where the report's overshoot is taken.
        assert {"fast_fill", "fill_hold"} <= set(traj.clutches["B"].phases)


def test_the_controller_follows_the_profile_tick_by_tick() -> None:
    # The segment walker against the profile's own sampling, steps and ramps included.
    traj = load_trajectory("engage-disengage")
    controller = build_controller(traj, RATE, keep_history=True)
    est = {c: ok(4.0e5) for c in "AB"}
    n = round(traj.end * RATE) + 50
    for k in range(n):
        controller.step(12.0 + k * DT, est)
    h = controller.history
    assert h is not None
    for c, profile in traj.clutches.items():
        expected = profile.sample(np.arange(n) / RATE)
        expected[~(expected > 0.0)] = np.nan
        got = h.arrays(c)["target"]
        assert np.array_equal(np.isnan(got), np.isnan(expected))
        assert np.allclose(got, expected, rtol=1e-12, atol=0.0, equal_nan=True)


def test_the_feedforward_pieces_are_the_inverse_map(static_map: StaticMap) -> None:
    # The per-tick piece of the map against the map itself, the held ends included.
    for p in np.concatenate((np.linspace(0.0, 3.0e6, 301), [1.2e6, 1.2e6 - 1.0, 1.2e6 + 1.0])):
        p0, p1, i0, slope = static_map.segment_of(float(p))
        assert p0 <= p < p1
        expected = float(static_map.current(np.array(p)))
        assert i0 + (p - (p0 if math.isfinite(p0) else 0.0)) * slope == pytest.approx(expected, abs=1e-12)
