"""The step test that sees the kiss point in PS4 (gateway/estimators/kiss_detector.py)."""

from __future__ import annotations

import numpy as np
import pytest

from clutch_gateway.gateway.estimators.kiss_detector import KissStepDetector

#: As gateway/params/ukf.toml at 1 kHz: 15 ms of fit, 3 ms of step, 10 kPa.
FIT, STEP, THRESHOLD = 15, 3, 0.010
#: PS4 during a regulated fill: a ramp of 5 kPa/ms with the rig's 3 kPa noise, in MPa.
SLOPE, NOISE = 0.005, 0.003


def _fill(rng: np.random.Generator, n: int, step_at: int | None = None, height: float = 0.0) -> np.ndarray:
    k = np.arange(n)
    ps4 = 0.2 + SLOPE * k + rng.normal(0.0, NOISE, n)
    if step_at is not None:
        ps4[step_at:] += height
    return ps4


def _first_fire(detector: KissStepDetector, samples: np.ndarray) -> int | None:
    for k, z in enumerate(samples):
        if detector.add(float(z)):
            return k
    return None


def test_the_height_is_that_of_a_step_on_a_ramp_exactly() -> None:
    detector = KissStepDetector(FIT, STEP, THRESHOLD)
    k = np.arange(FIT + STEP)
    fired = [detector.add(float(z)) for z in 0.3 + SLOPE * k + 0.017 * (k >= FIT)]
    assert fired[-1] and not any(fired[:-1])
    assert detector.height == pytest.approx(0.017, abs=1e-12)


def test_a_noisy_ramp_fires_as_rarely_as_its_noise_allows() -> None:
    # The fitted height has std 2.5 kPa at 3 kPa noise: the threshold is 4.0 std, one
    # window in 35 000. The UKF watches 50-100 ms of each fill: a false kiss in 0.3 %.
    rng = np.random.default_rng(0)
    detector = KissStepDetector(FIT, STEP, THRESHOLD)
    fires = sum(detector.add(float(z)) for z in _fill(rng, 100_000))
    assert fires <= 10


@pytest.mark.parametrize("seed", range(5))
def test_a_kiss_sized_step_fires_within_the_step_window(seed: int) -> None:
    rng = np.random.default_rng(seed)
    onset = 100
    fire = _first_fire(KissStepDetector(FIT, STEP, THRESHOLD), _fill(rng, 200, onset, 0.015))
    assert fire is not None and onset <= fire <= onset + STEP


@pytest.mark.parametrize("height", [0.03, 0.06, 0.3])
def test_a_spike_anywhere_in_the_window_never_fires(height: float) -> None:
    # A spike the innovation gate lets through (under 10 sigma of the prediction, 0.1 MPa
    # in a fill) moves the fitted height as a step would; it stands out in one sample.
    rng = np.random.default_rng(7)
    samples = _fill(rng, 60)
    for at in range(FIT + STEP, 60 - FIT - STEP):
        spiked = samples.copy()
        spiked[at] += height
        assert _first_fire(KissStepDetector(FIT, STEP, THRESHOLD), spiked) is None, at


def test_clear_needs_a_full_window_of_new_samples() -> None:
    detector = KissStepDetector(FIT, STEP, THRESHOLD)
    k = np.arange(FIT + STEP)
    samples = 0.3 + 0.05 * (k >= FIT)
    for z in samples[:-1]:
        detector.add(float(z))
    detector.clear()
    assert not detector.add(float(samples[-1]))
    assert np.isnan(detector.height)


@pytest.mark.parametrize(("fit", "step", "threshold"), [(2, 3, 0.01), (15, 0, 0.01), (15, 3, 0.0),
                                                        (15, 3, float("nan"))])
def test_a_window_or_threshold_that_cannot_work_is_refused(fit: int, step: int, threshold: float) -> None:
    with pytest.raises(ValueError):
        KissStepDetector(fit, step, threshold)
