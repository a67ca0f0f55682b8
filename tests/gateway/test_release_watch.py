"""The UKF's release watch: a floor under the estimate while PS4 shows the piston retracting.

Unit tests of :class:`~clutch_gateway.gateway.estimators.release_watch.ReleaseWatch` on
made-up ticks (filter units: A, MPa, mm), and the watch on a recorded upshift of the
default rig, where clutch A's model piston reaches its stop some 35 ms before the rig's.
"""

from __future__ import annotations

from pathlib import Path
from types import MappingProxyType

import numpy as np

from clutch_gateway.gateway.config import GatewayConfig
from clutch_gateway.gateway.estimators.base import Status
from clutch_gateway.gateway.estimators.release_watch import STROKING, ReleaseWatch
from clutch_gateway.gateway.replay import replay
from clutch_gateway.plant.recorder import record_scenario

SPRING = 0.1
FLOW = 0.015
HOLD_MAX = 0.1
DT = 1e-3


def _watch() -> ReleaseWatch:
    return ReleaseWatch(current_off=0.05, current_on=0.06, flow_threshold=FLOW, spring_pressure=SPRING,
                        arm_stroke=0.3, hold_max=HOLD_MAX)


def test_the_floor_holds_the_last_stroking_estimate_until_ps4_shows_the_stop() -> None:
    w = _watch()
    assert w.update(0.3, 0.9, 1.6, 0.9, DT) == 0.9 and not w.armed
    # The current below the dead band with the piston stroked: watched.
    assert w.update(0.0, 0.5, 1.2, 0.4, DT) == 0.4 and w.armed
    # Still stroking: the estimate passes and becomes the floor (at most the spring's).
    assert w.update(0.0, 0.03, 0.2, 0.3, DT) == 0.3 and w.level == SPRING
    assert w.update(0.0, 0.03, 2 * STROKING, 0.092, DT) == 0.092 and w.level == 0.092
    # The filter's piston on its stop drops p_c; PS4 still shows the flow: held.
    assert w.update(0.0, 0.03, 0.0, 0.008, DT) == 0.092 and w.held
    # A tick without a new PS4 sample holds on.
    assert w.update(0.0, None, 0.0, 0.001, DT) == 0.092 and w.held
    # PS4 at the threshold: the piston is on its stop, the watch ends and stays off.
    assert w.update(0.0, FLOW, 0.0, 0.001, DT) == 0.001 and not w.armed and not w.held
    assert w.update(0.0, 0.03, 0.0, 0.001, DT) == 0.001


def test_a_current_on_the_dead_bands_edge_keeps_the_watch() -> None:
    # The sine's end: the current ramps down to 0.05 A and the driver's ripple takes it
    # back and forth across; the watch started on the first tick below stays on.
    w = _watch()
    currents = [0.049, 0.051, 0.048, 0.052, 0.050]
    for k, current in enumerate(currents):
        w.update(current, 0.03, 0.5 - 0.1 * k, 0.1, DT)
    assert w.armed and w.update(0.051, 0.03, 0.0, 0.0, DT) == 0.1 and w.held


def test_a_current_back_above_the_dead_band_ends_the_watch() -> None:
    # A sine's trough: the current dips into the dead band and comes back while the piston
    # still strokes. From 0.06 A on PS4 is the valve's output again, not the return flow:
    # the rig's piston may reach its stop with PS4 still above the threshold.
    w = _watch()
    w.update(0.04, 0.05, 0.4, 0.1, DT)
    assert w.armed
    assert w.update(0.065, 0.04, 0.2, 0.1, DT) == 0.1 and not w.armed
    assert w.update(0.065, 0.03, 0.0, 0.02, DT) == 0.02 and not w.held


def test_a_release_from_near_the_stop_is_not_held_and_no_floor_outlasts_its_limit() -> None:
    near = _watch()
    near.update(0.3, 0.2, 0.2, 0.1, DT)
    near.update(0.0, 0.03, 0.1, 0.05, DT)
    assert not near.armed and near.update(0.0, 0.03, 0.0, 0.0, DT) == 0.0
    # A NaN current is not below the dead band: it starts nothing.
    assert _watch().update(float("nan"), 0.03, 1.0, 0.0, DT) == 0.0
    # A PS4 offset that never lets PS4 fall: the floor ends after hold_max.
    stuck = _watch()
    stuck.update(0.0, 0.03, 1.0, 0.1, DT)
    held = sum(stuck.update(0.0, 0.03, 0.0, 0.0, DT) > 0.0 for _ in range(round(3 * HOLD_MAX / DT)))
    assert round(HOLD_MAX / DT) <= held <= round(HOLD_MAX / DT) + 1 and not stuck.armed


def _clutch_a_errors(log: Path, options: dict[str, float]) -> tuple[float, int]:
    cfg = GatewayConfig(options=MappingProxyType({"ukf": MappingProxyType(options)}))
    a = replay(log, None, cfg).series["A"]
    ok = (a.status == int(Status.OK)) & np.isfinite(a.ps3) & np.isfinite(a.pressure)
    err = np.abs(a.pressure - a.ps3)[ok] / 1e6
    return float(err.max()), int(np.count_nonzero(err > 0.05))


def test_the_watch_holds_clutch_as_release_after_the_upshift(tmp_path: Path) -> None:
    # Seed 0 (a tuning seed) at 5 % mismatch, default rig: without the watch (a threshold
    # above any PS4 of a retraction ends it at once) the estimate is 0.1 MPa low for some
    # 30 ms after the upshift's release of A, where PS4 still shows the flow to tank.
    log = tmp_path / "shift.log"
    record_scenario("shift-1-2", log, seed=0, mismatch=0.05)
    watched, watched_over = _clutch_a_errors(log, {})
    unwatched, unwatched_over = _clutch_a_errors(log, {"release_flow_threshold": 0.5})
    assert unwatched >= 0.09 and unwatched_over >= 20
    assert watched <= 0.06 and watched_over <= unwatched_over - 20
