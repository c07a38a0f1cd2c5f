"""The noise-floor guard: before the admittance is armed, what would the switching rule see if
nobody touched the vehicle?

The rule switches when |f̂| stays above the threshold for a whole dwell, so the level that counts
is not a single peak but the highest level the untouched estimate *held* for a dwell: the maximum
over the measurement of the running minimum of |f̂| over `dwell_s`. A threshold is safe when it
clears that level by SAFETY_FACTOR (a few seconds of hover show only a handful of dwell windows;
the factor covers the longer flight). Measured on the force estimate after the calibration
offset and its slow trend are removed (the estimate still settles after take-off), in newtons;
world NED. The 95th percentile of single samples is reported beside it.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

SAFETY_FACTOR = 2.0


@dataclass(frozen=True)
class NoiseFloor:
    dwell_floor_n: float  # the highest |f̂| held for a whole dwell while untouched
    p95_n: float  # 95th percentile of single-sample |f̂|
    dwell_s: float
    duration_s: float  # how long it was measured
    t_s: np.ndarray = field(repr=False, compare=False, default=None)  # the measurement, for other dwells
    norm_n: np.ndarray = field(repr=False, compare=False, default=None)

    def for_dwell(self, dwell_s: float) -> "NoiseFloor":
        """The same measurement judged with another dwell (a shorter one holds higher levels)."""
        return measure_norms(self.t_s, self.norm_n, dwell_s)

    @property
    def safe_threshold_n(self) -> float:
        """The smallest switching threshold this noise allows."""
        return SAFETY_FACTOR * self.dwell_floor_n

    def verdict(self, threshold_n: float) -> str | None:
        """None when `threshold_n` is safe, else the line that says why the admittance stays off."""
        if threshold_n >= self.safe_threshold_n:
            return None
        return (f"force noise floor {self.dwell_floor_n:.2f} N held over the {self.dwell_s:g} s dwell "
                f"(single samples p95 {self.p95_n:.2f} N): threshold {threshold_n:.2f} N is not safely above it; "
                f"admittance stays off, position hold only (the smallest safe threshold is "
                f"{self.safe_threshold_n:.2f} N)")

    def summary(self) -> str:
        return (f"force noise floor {self.dwell_floor_n:.3f} N over the {self.dwell_s:g} s dwell, "
                f"p95 {self.p95_n:.3f} N, over {self.duration_s:.1f} s: safe threshold ≥ {self.safe_threshold_n:.2f} N")


def measure(t_s: np.ndarray, force_ned_n: np.ndarray, dwell_s: float) -> NoiseFloor:
    """The noise floor of force samples (N, 3) at times t_s (s, increasing): each axis's linear
    trend (offset and slow settling) is removed first."""
    t = np.asarray(t_s, float)
    f = np.asarray(force_ned_n, float)
    if len(t) > 2:
        fit = np.polynomial.polynomial.polyfit(t - t[0], f, 1)
        f = f - np.polynomial.polynomial.polyval(t - t[0], fit).T
    return measure_norms(t, np.linalg.norm(f, axis=1), dwell_s)


def measure_norms(t: np.ndarray, norm: np.ndarray, dwell_s: float) -> NoiseFloor:
    floor = running_min_max(t, norm, dwell_s) if len(t) else 0.0
    p95 = float(np.percentile(norm, 95)) if len(norm) else 0.0
    return NoiseFloor(floor, p95, dwell_s, float(t[-1] - t[0]) if len(t) else 0.0, t, norm)


def running_min_max(t_s: np.ndarray, values: np.ndarray, window_s: float) -> float:
    """max over the windows [t − window_s, t] that fit in the record of min(values in the window):
    the highest level the series stayed above for a whole window (a monotonic deque, O(n))."""
    window: deque[int] = deque()  # indices of an increasing run of values
    best = 0.0
    for i, (t, v) in enumerate(zip(t_s.tolist(), values.tolist())):
        while window and values[window[-1]] >= v:
            window.pop()
        window.append(i)
        while t_s[window[0]] < t - window_s:
            window.popleft()
        if t - t_s[0] >= window_s:
            best = max(best, float(values[window[0]]))
    return best
