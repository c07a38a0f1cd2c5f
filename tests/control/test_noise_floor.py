import numpy as np
import pytest

from groundstation.control.noise_floor import measure, running_min_max


def test_running_min_max_is_the_level_held_for_a_window():
    t = np.arange(0, 3, 0.01)
    v = np.full(t.shape, 0.1)
    v[(t >= 1.0) & (t < 1.35)] = 0.5  # held above 0.5 for 0.35 s
    v[(t >= 2.0) & (t < 2.2)] = 0.9  # a higher but shorter peak
    assert running_min_max(t, v, 0.3) == pytest.approx(0.5)
    assert running_min_max(t, v, 0.4) == pytest.approx(0.1)
    assert running_min_max(t, v, 0.15) == pytest.approx(0.9)


def test_white_noise_floor_is_below_its_peaks_and_verdicts_follow():
    rng = np.random.default_rng(1)
    t = np.arange(0, 2.5, 0.01)
    f = rng.normal(0, 0.05, (len(t), 3))
    nf = measure(t, f, 0.3)
    assert nf.dwell_floor_n < nf.p95_n  # holding a level is harder than touching it once
    assert nf.verdict(0.3) is None
    line = nf.verdict(0.05)
    assert line is not None and "admittance stays off" in line and f"{nf.safe_threshold_n:.2f} N" in line


def test_a_slow_bias_wander_is_a_high_floor():
    t = np.arange(0, 2.5, 0.01)
    f = np.zeros((len(t), 3))
    f[:, 1] = 0.4 * np.sin(2 * np.pi * t / 2.0)  # GNSS-grade wander: slow, large
    nf = measure(t, f, 0.3)
    assert nf.dwell_floor_n > 0.3
    assert nf.safe_threshold_n > 0.6 and nf.verdict(0.3) is not None
