"""The UKF's kiss-point watch on its own: when a fill is watched, the hold, the kiss taken in at its onset.

A two-state filter stands in for the UKF's seven: x = [x_c (mm), xi], stroke 2 mm.
"""

from __future__ import annotations

import numpy as np
import pytest

from clutch_gateway.gateway.estimators.kiss_detector import KissStepDetector, KissWatch

STROKE = 2.0
PISTON, KISS = 0, 1


def _watch(*, detection_std: float = 0.01, prior_variance: float = 0.04) -> KissWatch:
    return KissWatch(KissStepDetector(3, 2, 0.01), stroke=STROKE, watch_from=0.5, lead=0.1, gain_max=1.4,
                     detection_std=detection_std, prior_variance=prior_variance, piston=PISTON, kiss=KISS)


def _state(piston: float, xi: float = 1.0) -> np.ndarray:
    return np.array([piston, xi])


P = np.diag([0.01, 0.04])


def _closed() -> bool:
    return False


def _open() -> bool:
    return True


def test_a_regulated_fill_past_watch_from_is_watched_and_the_kiss_point_held_ahead() -> None:
    w = _watch()
    # Below half the stroke, or with the inlet wide open, the fill is not watched.
    assert not w.arm(_state(0.9), P, _closed) and w.hold == 0.0
    assert not w.arm(_state(1.2), P, _open) and w.hold == 0.0
    assert w.arm(_state(1.2), P, _closed)
    # lead 0.1 mm plus 3 std (0.3 mm) ahead of the piston at 1.2 mm, over the 2 mm stroke.
    assert w.hold == pytest.approx((1.2 + 0.3 + 0.1) / STROKE)
    # Never lowered within a fill.
    assert w.arm(_state(1.1), P, _closed) and w.hold == pytest.approx(0.8)
    # Capped where a kiss the detector missed comes after all.
    w.arm(_state(3.0), P, _closed)
    assert w.hold == 1.4


def test_the_wide_open_test_is_asked_only_when_it_can_matter() -> None:
    asked: list[bool] = []

    def wide_open() -> bool:
        asked.append(True)
        return False

    w = _watch()
    w.arm(_state(0.9), P, wide_open)
    assert asked == []
    w.arm(_state(1.2), P, wide_open)
    assert asked == [True]


def test_a_kiss_the_model_reaches_ends_the_watch_until_the_piston_is_back() -> None:
    w = _watch()
    assert w.arm(_state(1.2), P, _closed)
    w.settle(_state(1.5, xi=1.0))  # 1.5 mm < max(xi, hold 0.8) x 2 mm
    assert not w.seen
    w.settle(_state(2.0, xi=1.0))
    assert w.seen
    assert not w.arm(_state(1.8), P, _closed), "a fill whose kiss is seen is not watched again"
    # Back below half of watch_from (0.5 mm): the next fill is watched, the hold starts afresh.
    assert not w.arm(_state(0.4), P, _closed)
    assert not w.seen and w.hold == 0.0
    assert w.arm(_state(1.2), P, _closed)


def test_a_refused_or_missing_sample_needs_a_full_window_of_new_ones() -> None:
    ramp_and_step = [0.0, 0.001, 0.002, 0.053, 0.054]
    w = _watch()
    assert [w.sample(z, False) for z in ramp_and_step] == [False] * 4 + [True]
    w = _watch()
    assert [w.sample(z, False) for z in ramp_and_step[:3]] == [False] * 3
    assert not w.sample(0.053, True)
    assert [w.sample(z, False) for z in ramp_and_step] == [False] * 4 + [True]
    assert not w.sample(None, False)
    assert not w.sample(0.054, False)


def test_the_kiss_is_taken_in_at_the_onset_of_the_step() -> None:
    w = _watch(detection_std=1e-4)
    w.arm(_state(1.2), P, _closed)
    first, later = _state(1.9, xi=0.8), _state(2.1, xi=0.8)
    correlated = np.array([[0.01, 0.015], [0.015, 0.09]])
    w.remember(first, correlated, 0.3, 1e-3, 0.5)
    first[PISTON] = 99.0  # the watch keeps its own copy
    w.remember(later, P, 0.31, 1e-3, 0.55)
    x, P_kiss, ticks = w.onset(np.eye(2))
    assert [(t[2], t[3], t[4]) for t in ticks] == [(0.3, 1e-3, 0.5), (0.31, 1e-3, 0.55)]
    assert w.hold == 0.0, "the ticks are run again without the hold"
    # The kiss measurement xi - x_c / stroke = 0 holds to its std at the first tick's state.
    assert x[KISS] - x[PISTON] / STROKE == pytest.approx(0.0, abs=1e-6)
    assert np.allclose(P_kiss, P_kiss.T) and np.all(np.linalg.eigvalsh(P_kiss) >= -1e-15)
    # xi was reset to its prior (variance 0.04, uncorrelated): the piston, far surer
    # (0.01 mm^2 against 0.04 x 4 mm^2), hardly moved; xi went most of the way to it.
    assert abs(x[PISTON] - 1.9) < 0.02 and x[KISS] - 0.8 > 0.1
    w2 = _watch(detection_std=1e-4)
    w2.remember(_state(1.9, xi=0.8), np.diag([0.01, 0.5]), 0.3, 1e-3, 0.5)
    x2, P2, _ = w2.onset(np.eye(2))
    assert np.allclose(x2, x) and np.allclose(P2, P_kiss), "xi's prior, not its last covariance"
    w.taken()
    assert w.seen
    assert not w.arm(_state(2.2), P, _closed)


def test_a_restart_forgets_the_samples_and_the_kiss_but_keeps_the_hold() -> None:
    w = _watch()
    w.arm(_state(1.2), P, _closed)
    for z in (0.0, 0.001, 0.002):
        w.sample(z, False)
    w.settle(_state(2.0))
    assert w.seen
    w.reset()
    assert not w.seen and w.hold == pytest.approx(0.8)
    assert [w.sample(z, False) for z in (0.003, 0.054)] == [False, False]
