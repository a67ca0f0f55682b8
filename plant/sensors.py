"""Sensor models of the rig: what the transducers report of the true physical values.

Each measured channel is ``quantise(truth + offset + noise)``: white Gaussian noise of
standard deviation ``*_noise``, a constant ``*_offset`` and rounding to ``*_resolution``
(never finer than the DBC's), all read from ``plant/params/sensors.toml``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from clutch_gateway.calib.parameters import ParameterSet

#: Measured channels, in the column order of the rig's output arrays (SI units).
CHANNELS = (
    "current_a",
    "current_b",
    "ps1_a",
    "ps2_a",
    "ps3_a",
    "ps4_a",
    "ps1_b",
    "ps2_b",
    "ps3_b",
    "ps4_b",
    "engine_speed",
    "turbine_speed",
    "output_speed",
)

CHANNEL_INDEX = {name: i for i, name in enumerate(CHANNELS)}


def _parameter_names(channel: str) -> tuple[str, str, str]:
    """(noise, offset, resolution) parameter names of ``channel``."""
    if channel.startswith("current"):
        return "current_noise", "current_offset", "current_resolution"
    if channel.startswith("ps"):
        role = channel.split("_")[0]
        return f"{role}_noise", f"{role}_offset", "pressure_resolution"
    return "speed_noise", "speed_offset", "speed_resolution"


@dataclass(frozen=True)
class SensorModel:
    """Noise, offset and resolution of every channel in :data:`CHANNELS`."""

    noise: np.ndarray
    offset: np.ndarray
    resolution: np.ndarray

    @classmethod
    def from_parameters(cls, params: ParameterSet, *, noiseless: bool = False) -> SensorModel:
        """Build the model from the ``sensors`` parameter set.

        ``noiseless`` keeps offsets and quantisation but drops the noise: the ideal
        instrument, for calibration plots and reference runs.
        """
        names = [_parameter_names(ch) for ch in CHANNELS]
        noise = np.array([0.0 if noiseless else params.scalar(n) for n, _, _ in names])
        offset = np.array([params.scalar(o) for _, o, _ in names])
        resolution = np.array([params.scalar(r) for _, _, r in names])
        return cls(noise, offset, resolution)

    def measure(self, truth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Measured values of ``truth`` (shape ``(n, len(CHANNELS))``, SI units)."""
        truth = np.asarray(truth, dtype=np.float64)
        measured = np.empty_like(truth)
        measure_into(
            truth, rng.standard_normal(truth.shape), self.noise, self.offset, self.resolution, measured
        )
        return measured


@njit(cache=True, error_model="numpy")
def measure_into(
    truth: np.ndarray,
    normals: np.ndarray,
    noise: np.ndarray,
    offset: np.ndarray,
    resolution: np.ndarray,
    out: np.ndarray,
) -> None:
    """``quantise(truth + offset + noise * normals)`` into ``out``, all of shape ``(n, len(CHANNELS))``.

    ``normals`` are standard normal draws; rounding is to the nearest multiple of the
    resolution, halves to even (``np.round``). Compiled, so that the rig's 1 ms tick
    measures its 13 channels inside the call that simulates it.
    """
    for k in range(truth.shape[0]):
        for c in range(truth.shape[1]):
            noisy = truth[k, c] + offset[c] + noise[c] * normals[k, c]
            out[k, c] = np.rint(noisy / resolution[c]) * resolution[c]
