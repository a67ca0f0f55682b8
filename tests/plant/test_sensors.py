"""Sensor models: noise statistics, offsets and quantisation at the configured resolution."""

from __future__ import annotations

import numpy as np
import pytest

from clutch_gateway.plant.parameters import default_parameters
from clutch_gateway.plant.sensors import CHANNEL_INDEX, CHANNELS, SensorModel


@pytest.fixture
def model() -> SensorModel:
    return SensorModel.from_parameters(default_parameters("sensors"))


def test_every_channel_has_a_model(model: SensorModel) -> None:
    assert model.noise.shape == model.offset.shape == model.resolution.shape == (len(CHANNELS),)
    assert np.all(model.resolution > 0)


def test_noise_has_the_configured_standard_deviation(model: SensorModel) -> None:
    truth = np.full((20000, len(CHANNELS)), 1.0e6)
    measured = model.measure(truth, np.random.default_rng(3))
    col = CHANNEL_INDEX["ps4_a"]
    assert np.std(measured[:, col]) == pytest.approx(model.noise[col], rel=0.05)
    assert np.mean(measured[:, col]) == pytest.approx(1.0e6, abs=100.0)


def test_measurements_are_quantised(model: SensorModel) -> None:
    truth = np.random.default_rng(1).uniform(0, 1e6, (100, len(CHANNELS)))
    measured = model.measure(truth, np.random.default_rng(2))
    steps = measured / model.resolution
    assert np.allclose(steps, np.round(steps))


def test_offsets_and_noiseless(model: SensorModel) -> None:
    params = default_parameters("sensors").with_values(ps3_offset=2.0e4)
    biased = SensorModel.from_parameters(params, noiseless=True)
    truth = np.full((10, len(CHANNELS)), 5.0e5)
    measured = biased.measure(truth, np.random.default_rng(0))
    assert np.all(measured[:, CHANNEL_INDEX["ps3_b"]] == pytest.approx(5.2e5))
    assert np.all(measured[:, CHANNEL_INDEX["ps4_b"]] == pytest.approx(5.0e5))


def test_same_seed_same_noise(model: SensorModel) -> None:
    truth = np.zeros((50, len(CHANNELS)))
    a = model.measure(truth, np.random.default_rng(11))
    b = model.measure(truth, np.random.default_rng(11))
    assert np.array_equal(a, b)


def test_compiled_measurement_is_numpys_formula_bit_for_bit(model: SensorModel) -> None:
    # Halfway cases included: rounding is to even, as np.round.
    rng = np.random.default_rng(12)
    truth = rng.uniform(-1e3, 2e6, (500, len(CHANNELS)))
    truth[:50] = np.round(truth[:50] / model.resolution) * model.resolution + 0.5 * model.resolution
    noiseless = SensorModel(np.zeros_like(model.noise), model.offset, model.resolution)
    for m in (model, noiseless):
        normals = np.random.default_rng(13).standard_normal(truth.shape)
        expected = np.round((truth + m.offset + m.noise * normals) / m.resolution) * m.resolution
        got = m.measure(truth, np.random.default_rng(13))
        assert np.array_equal(got.view(np.int64), expected.view(np.int64))
