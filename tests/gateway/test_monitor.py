"""The innovation monitor: windowed chi-square test of the NIS, and the frozen-signal check."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from scipy.stats import chi2

from clutch_gateway.gateway.estimators import monitor
from clutch_gateway.gateway.estimators.monitor import NisMonitor, RepeatCounter, chi2_quantile


def test_the_bounds_are_the_chi_square_quantiles() -> None:
    m = NisMonitor(100, 0.9999)
    assert m.bound == pytest.approx(chi2.ppf(0.9999, 100))
    assert m.clip == pytest.approx(chi2.ppf(0.9999, 1))
    assert (m.bound, m.clip) == pytest.approx((161.32, 15.14), abs=0.01)


@pytest.mark.parametrize("confidence", [0.5, 0.9, 0.99, 0.999, 0.9999, 0.99999])
def test_the_quantile_without_scipy_stats_is_chi2_ppf_to_the_bit(confidence: float) -> None:
    # scipy.special.chdtri(n, 1 - c) differs from chi2.ppf in the last bits for a fifth of these.
    for dof in [*range(1, 301), 1000, 2000]:
        assert chi2_quantile(confidence, dof) == float(chi2.ppf(confidence, dof))


def test_the_precomputed_quantiles_are_scipys_to_the_bit() -> None:
    assert monitor._PRECOMPUTED
    for (confidence, dof), value in monitor._PRECOMPUTED.items():
        assert value == float(chi2.ppf(confidence, dof)), (confidence, dof)


def test_the_default_configuration_builds_without_scipy_special() -> None:
    # Start-up: the default gateway's monitors take precomputed quantiles, so building
    # its core (both clutches' UKFs) imports no scipy.special.
    code = (
        "import sys\n"
        "from clutch_gateway.dbc import load_database\n"
        "from clutch_gateway.gateway.config import load_config\n"
        "from clutch_gateway.gateway.core import GatewayCore\n"
        "core = GatewayCore(load_database(), load_config({}, {}, None))\n"
        "print(sorted(core.estimators), 'scipy.special' in sys.modules)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.split("\n")[0] == "['A', 'B'] False"


def test_the_window_sums_the_last_n_clipped_samples() -> None:
    rng = np.random.default_rng(1)
    m = NisMonitor(7, 0.99)
    values = list(rng.chisquare(1, 60) * rng.choice([1.0, 10.0], 60))
    values[20] = math.nan
    for k, v in enumerate(values):
        alarm = m.add(v)
        window = [m.clip if not x < m.clip else x for x in values[max(0, k - 6) : k + 1]]
        assert m.total == pytest.approx(sum(window), abs=1e-12)
        assert m.outliers == sum(x == m.clip for x in window)
        assert alarm == (sum(window) > m.bound)
        assert m.full == (k >= 6)


def test_one_outlier_alone_never_raises_the_alarm_many_do() -> None:
    m = NisMonitor(100, 0.9999)
    assert not m.add(1e12)
    assert not m.consistent(1e12) and m.consistent(1.0)
    alarms = [m.add(1e3) for _ in range(20)]
    # Each adds the clip (15.14): the sum passes the bound (161.32) at the 11th outlier.
    assert alarms.index(True) == 9
    m.reset()
    assert (m.total, m.samples, m.outliers) == (0.0, 0, 0) and not m.full


def test_a_consistent_filter_rarely_alarms() -> None:
    # Chi-square(1) samples, as a consistent filter's NIS: the clipped window exceeds its
    # 0.999 bound in well under one window in a thousand.
    rng = np.random.default_rng(2)
    m = NisMonitor(50, 0.999)
    alarms = sum(m.add(float(x)) for x in rng.chisquare(1, 200_000))
    assert alarms / 200_000 < 1e-3


@pytest.mark.parametrize(("window", "confidence"), [(0, 0.99), (10, 0.0), (10, 1.0), (10, math.nan)])
def test_bad_parameters_are_refused(window: int, confidence: float) -> None:
    with pytest.raises(ValueError, match="NIS"):
        NisMonitor(window, confidence)


def test_a_frozen_signal_is_a_run_of_equal_samples() -> None:
    r = RepeatCounter(3)
    frozen = [r.add(v) for v in (1.0, 1.0, 1.0, 1.0, 2.0, 2.0, 2.0)]
    assert frozen == [False, False, True, True, False, False, True]
    r.reset()
    assert not r.add(2.0)
    off = RepeatCounter(0)
    assert not any(off.add(5.0) for _ in range(100))
    with pytest.raises(ValueError, match="non-negative"):
        RepeatCounter(-1)
