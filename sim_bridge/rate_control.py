"""PX4's body-rate loop: the gyro filtering that feeds it and the PID, as the firmware runs them.

Read from PX4 (not copied): src/modules/sensors/vehicle_angular_velocity/VehicleAngularVelocity.cpp
(a 2nd-order Butterworth low-pass at IMU_GYRO_CUTOFF on the gyro, math::LowPassFilter2p; the
derivative of the *filtered* rate through a 1st-order AlphaFilter at IMU_DGYRO_CUTOFF, the D term's
input), src/lib/rate_control/rate_control.cpp (the PID) and
src/modules/mc_rate_control/MulticopterRateControl.cpp (gains x MC_*RATE_K, the integrator frozen
while landed or maybe landed and reset while disarmed, the yaw torque low-pass at MC_YAW_TQ_CUTOFF).

    torque = P e + I_state - D (d/dt rate_filtered) + FF rate_sp,   e = rate_sp - rate_filtered
    I_state += f(e) I e dt, clamped to +-MC_*_INT_LIM,  f(e) = max(0, 1 - (e / 400 deg/s)^2)

where an axis the control allocator saturated (sim_bridge.allocation) only integrates errors that
unwind it. The torque is PX4's normalized torque setpoint (-1..1 is full authority), body FRD.
The updates are sim_bridge.kernel's (compiled: this runs at the gyro rate for every simulated
vehicle); the state is in float64 arrays that FlightController hands the kernel.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from sim_bridge import kernel

AXES = ("ROLL", "PITCH", "YAW")
INT_LIMITS = ("MC_RR_INT_LIM", "MC_PR_INT_LIM", "MC_YR_INT_LIM")


def _biquad_lowpass(sample_rate_hz: float, cutoff_hz: float) -> tuple[float, float, float, float, float]:
    """(b0, b1, b2, a1, a2) of PX4's LowPassFilter2p; (1, 0, 0, 0, 0) (disabled) out of its range."""
    if sample_rate_hz <= 0.0 or cutoff_hz <= 0.0 or cutoff_hz >= sample_rate_hz / 2.0:
        return 1.0, 0.0, 0.0, 0.0, 0.0
    cutoff_hz = max(cutoff_hz, sample_rate_hz * 0.001)
    ohm = math.tan(math.pi * cutoff_hz / sample_rate_hz)
    c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
    b0 = ohm * ohm / c
    return b0, 2.0 * b0, b0, 2.0 * (ohm * ohm - 1.0) / c, (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c


def _alpha(sample_rate_hz: float, cutoff_hz: float) -> float:
    """AlphaFilter::setCutoffFreq's weight of a new sample; 1 (no filtering) out of its range."""
    if sample_rate_hz <= 0.0 or cutoff_hz <= 0.0 or cutoff_hz >= sample_rate_hz / 2.0:
        return 1.0
    dt_s, tau_s = 1.0 / sample_rate_hz, 1.0 / (2.0 * math.pi * cutoff_hz)
    return dt_s / (tau_s + dt_s)


class AngularVelocityFilter:
    """The rate and angular acceleration the rate controller reads, from raw gyro samples (FRD)."""

    def __init__(self, sample_rate_hz: float, gyro_cutoff_hz: float, dgyro_cutoff_hz: float) -> None:
        self._c = np.array((*_biquad_lowpass(sample_rate_hz, gyro_cutoff_hz), _alpha(sample_rate_hz, dgyro_cutoff_hz)))
        self._x = np.zeros(kernel.FILTER_SIZE)  # the biquads' delay elements: reset to the first sample

    def update(
        self, gyro_frd_rad_s: tuple[float, float, float], dt_s: float
    ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(filtered rate rad/s, filtered angular acceleration rad/s^2), body FRD, after one sample."""
        g0, g1, g2 = gyro_frd_rad_s
        y0, y1, y2, c0, c1, c2 = kernel.filter_update(self._x, self._c, float(g0), float(g1), float(g2), float(dt_s))
        return (y0, y1, y2), (c0, c1, c2)


class RateController:
    """PX4's multicopter rate PID on the filtered gyro; gains from the PX4 parameters (MC_*)."""

    def __init__(self, px4: Mapping[str, float]) -> None:
        k = [float(px4[f"MC_{a}RATE_K"]) for a in AXES]
        self._p = tuple(k[i] * px4[f"MC_{a}RATE_P"] for i, a in enumerate(AXES))
        self._i = tuple(k[i] * px4[f"MC_{a}RATE_I"] for i, a in enumerate(AXES))
        self._d = tuple(k[i] * px4[f"MC_{a}RATE_D"] for i, a in enumerate(AXES))
        self._ff = tuple(float(px4[f"MC_{a}RATE_FF"]) for a in AXES)
        self._int_limit = tuple(float(px4[name]) for name in INT_LIMITS)
        cutoff_hz = float(px4["MC_YAW_TQ_CUTOFF"])
        yaw_tau_s = 1.0 / (2.0 * math.pi * cutoff_hz) if cutoff_hz > 1.2e-7 else 0.0
        self._c = np.array((*self._p, *self._i, *self._d, *self._ff, *self._int_limit, yaw_tau_s))
        # integral (3), the yaw torque low-pass, and the saturation seen by the control allocator,
        # per axis: 1 where more torque of that sign could not be had, so the integrator must not
        # push further (PX4's anti-windup)
        self._x = np.zeros(kernel.RATE_SIZE)

    @property
    def integral(self) -> list[float]:
        return self._x[kernel.S_INTEGRAL:kernel.S_INTEGRAL + 3].tolist()

    @integral.setter
    def integral(self, values) -> None:
        self._x[kernel.S_INTEGRAL:kernel.S_INTEGRAL + 3] = values

    @property
    def saturated_positive(self) -> tuple[bool, bool, bool]:
        return tuple(bool(v) for v in self._x[kernel.S_SAT_POS:kernel.S_SAT_POS + 3])

    @saturated_positive.setter
    def saturated_positive(self, flags) -> None:
        self._x[kernel.S_SAT_POS:kernel.S_SAT_POS + 3] = [float(bool(f)) for f in flags]

    @property
    def saturated_negative(self) -> tuple[bool, bool, bool]:
        return tuple(bool(v) for v in self._x[kernel.S_SAT_NEG:kernel.S_SAT_NEG + 3])

    @saturated_negative.setter
    def saturated_negative(self, flags) -> None:
        self._x[kernel.S_SAT_NEG:kernel.S_SAT_NEG + 3] = [float(bool(f)) for f in flags]

    def reset_integral(self) -> None:
        self.integral = [0.0, 0.0, 0.0]

    def carry_state_from(self, other: RateController) -> None:
        """Continue where `other` (the same loop before a parameter change) was."""
        self._x[:] = other._x

    def update(
        self,
        rate_frd_rad_s: tuple[float, float, float],
        angular_accel_frd_rad_s2: tuple[float, float, float],
        rate_sp_frd_rad_s: tuple[float, float, float],
        dt_s: float,
        landed: bool,
    ) -> tuple[float, float, float]:
        """Normalized torque setpoint (body FRD) for one gyro sample; integrates unless landed."""
        r0, r1, r2 = rate_frd_rad_s
        a0, a1, a2 = angular_accel_frd_rad_s2
        s0, s1, s2 = rate_sp_frd_rad_s
        return kernel.rate_update(self._x, self._c, float(r0), float(r1), float(r2), float(a0), float(a1), float(a2),
                                  float(s0), float(s1), float(s2), float(dt_s), bool(landed))
