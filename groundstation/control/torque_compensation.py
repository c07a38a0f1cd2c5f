"""What of the estimated external torque the body-rate command may cancel, made safe for any
onboard rate loop.

The estimator reads a steady rate offset (a gyro bias, a constant torque) through its model of
the onboard rate loop, ω_ss = ω_cmd + T2·I⁻¹τ, and the command can subtract it. Against PX4's
rate controller, which has its own integrator and answers far slower in yaw than the model's T2,
the raw estimate also follows every transient the model gets wrong; subtracting that makes a loop
with PX4's and it oscillates (found on PX4 firmware: yaw-rate commands growing to 0.9 rad/s within
seconds of hover, motors saturated). So only the slow part is fed back — a first-order low-pass
of `time_constant_s`, far slower than any rate loop — and no more than `max_rad_s` per axis:
enough for a gyro bias, too little and too late to drive an oscillation. Body FRD, rad/s.
"""

from __future__ import annotations

import math

import numpy as np


class TorqueCompensation:
    def __init__(self, time_constant_s: float, max_rad_s: float):
        self.time_constant_s = time_constant_s
        self.max_rad_s = max_rad_s
        self._value = [0.0, 0.0, 0.0]

    def reset(self) -> None:
        self._value = [0.0, 0.0, 0.0]

    def update(self, dt_s: float, rate_offset_frd_rad_s: np.ndarray) -> np.ndarray:
        """The rate offset to subtract this tick, from the estimate's T2·I⁻¹τ̂ (FRD, rad/s)."""
        gain = -math.expm1(-dt_s / self.time_constant_s) if dt_s > 0 else 0.0
        m = self.max_rad_s
        self._value = [min(max(v + gain * (x - v), -m), m) for v, x in zip(self._value, rate_offset_frd_rad_s.tolist())]
        return np.array(self._value)
