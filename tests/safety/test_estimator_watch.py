"""EstimatorWatch judges a window of innovations: bursts of outliers add up, one good sample does
not clear them (the case found on PX4 firmware: NIS over the limit ~70 % of the time, in bursts
of at most 0.22 s)."""

import dataclasses

import numpy as np
import pytest

from groundstation import config
from groundstation.safety import EstimatorWatch

DT = 0.01


@pytest.fixture
def safety():
    return config.load().safety


def first_alarm(watch, nis_values):
    """Time of the first sample the watch distrusts, or None."""
    for i, nis in enumerate(nis_values):
        if watch.update(i * DT, True, float(nis)):
            return i * DT
    return None


def bursts(on_s, off_s, seconds, high=500.0, low=5.0):
    period = np.r_[np.full(round(on_s / DT), high), np.full(round(off_s / DT), low)]
    return np.tile(period, int(seconds / (on_s + off_s)) + 1)[: round(seconds / DT)]


def test_short_bursts_add_up_and_trip_it(safety):
    # 0.2 s over the limit, 0.08 s under: no run is anywhere near 0.5 s long, yet 70 % are outliers
    t = first_alarm(EstimatorWatch(safety), bursts(0.2, 0.08, 5.0))
    assert t is not None and t <= safety.outlier_window_s * 0.6


def test_one_good_sample_does_not_clear_a_run(safety):
    nis = np.full(200, 500.0)
    nis[::10] = 1.0  # every tenth innovation is fine
    t = first_alarm(EstimatorWatch(safety), nis)
    assert t is not None and t == pytest.approx(safety.outlier_fraction * safety.outlier_window_s, abs=2 * DT)


def test_rare_outliers_never_trip_it(safety):
    # one outlier sample every 0.2 s is 10 % of the time: below the 30 % of the default
    nis = np.full(1000, 5.0)
    nis[::20] = 500.0
    assert first_alarm(EstimatorWatch(safety), nis) is None


def test_it_recovers_once_the_window_is_clean(safety):
    watch = EstimatorWatch(safety)
    flags = [watch.update(i * DT, True, 500.0 if i < 100 else 5.0) for i in range(300)]
    assert flags[99]
    clean_after = (np.flatnonzero(flags)[-1] + 1) * DT
    # the last outlier leaves the window outlier_window_s after it, less the allowed fraction
    assert clean_after - 1.0 == pytest.approx((1 - safety.outlier_fraction) * safety.outlier_window_s, abs=2 * DT)
    assert watch.outlier_fraction == pytest.approx(0.0, abs=1e-9)


def test_unhealthy_or_nan_is_distrusted_at_once(safety):
    watch = EstimatorWatch(safety)
    assert not watch.update(0.0, True, 1.0)
    assert watch.update(0.01, False, 1.0)
    assert watch.update(0.02, True, float("nan"))


def test_fraction_is_configurable(safety):
    strict = dataclasses.replace(safety, outlier_fraction=0.05)
    nis = np.full(1000, 5.0)
    nis[::10] = 500.0  # 20 % of intervals touch an outlier
    assert first_alarm(EstimatorWatch(strict), nis) is not None
    assert first_alarm(EstimatorWatch(safety), nis) is None
