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
Plain floats, three axes unrolled: this runs at the gyro rate for every simulated vehicle.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

I_FACTOR_RATE_RAD_S = math.radians(400.0)  # rate_control.cpp: the I gain fades with larger errors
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
        self._b0, self._b1, self._b2, self._a1, self._a2 = _biquad_lowpass(sample_rate_hz, gyro_cutoff_hz)
        self._alpha = _alpha(sample_rate_hz, dgyro_cutoff_hz)
        self._d1: list[float] | None = None  # the biquads' delay elements; None until the first sample
        self._d2 = [0.0, 0.0, 0.0]
        self._last = [0.0, 0.0, 0.0]
        self._accel = [0.0, 0.0, 0.0]

    def update(
        self, gyro_frd_rad_s: tuple[float, float, float], dt_s: float
    ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(filtered rate rad/s, filtered angular acceleration rad/s^2), body FRD, after one sample."""
        b0, b1, b2, a1, a2 = self._b0, self._b1, self._b2, self._a1, self._a2
        g0, g1, g2 = gyro_frd_rad_s
        if self._d1 is None:  # PX4 resets the filters to the first sample (their steady state)
            k = 1.0 / (1.0 + a1 + a2)
            self._d1 = [g0 * k, g1 * k, g2 * k]
            self._d2 = list(self._d1)
            self._last = [g0, g1, g2]
        (p0, p1, p2), (q0, q1, q2) = self._d1, self._d2  # delay elements -1 and -2
        n0 = g0 - p0 * a1 - q0 * a2
        n1 = g1 - p1 * a1 - q1 * a2
        n2 = g2 - p2 * a1 - q2 * a2
        y0 = n0 * b0 + p0 * b1 + q0 * b2
        y1 = n1 * b0 + p1 * b1 + q1 * b2
        y2 = n2 * b0 + p2 * b1 + q2 * b2
        self._d2, self._d1 = self._d1, [n0, n1, n2]
        l0, l1, l2 = self._last
        self._last = [y0, y1, y2]
        c0, c1, c2 = self._accel
        inv_dt, alpha = 1.0 / dt_s, self._alpha
        c0 += alpha * ((y0 - l0) * inv_dt - c0)
        c1 += alpha * ((y1 - l1) * inv_dt - c1)
        c2 += alpha * ((y2 - l2) * inv_dt - c2)
        self._accel = [c0, c1, c2]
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
        self._yaw_tau_s = 1.0 / (2.0 * math.pi * cutoff_hz) if cutoff_hz > 1.2e-7 else 0.0
        self.integral = [0.0, 0.0, 0.0]
        self._yaw_torque = 0.0
        # Saturation seen by the control allocator, per axis: True where more torque of that sign
        # could not be had, so the integrator must not push further (PX4's anti-windup).
        self.saturated_positive = (False, False, False)
        self.saturated_negative = (False, False, False)

    def reset_integral(self) -> None:
        self.integral = [0.0, 0.0, 0.0]

    def carry_state_from(self, other: RateController) -> None:
        """Continue where `other` (the same loop before a parameter change) was."""
        self.integral = list(other.integral)
        self._yaw_torque = other._yaw_torque
        self.saturated_positive, self.saturated_negative = other.saturated_positive, other.saturated_negative

    def update(
        self,
        rate_frd_rad_s: tuple[float, float, float],
        angular_accel_frd_rad_s2: tuple[float, float, float],
        rate_sp_frd_rad_s: tuple[float, float, float],
        dt_s: float,
        landed: bool,
    ) -> tuple[float, float, float]:
        """Normalized torque setpoint (body FRD) for one gyro sample; integrates unless landed."""
        dt_s = min(max(dt_s, 0.000125), 0.02)  # MulticopterRateControl's guard
        r0, r1, r2 = rate_frd_rad_s
        a0, a1, a2 = angular_accel_frd_rad_s2
        s0, s1, s2 = rate_sp_frd_rad_s
        e0, e1, e2 = s0 - r0, s1 - r1, s2 - r2
        p0, p1, p2 = self._p
        d0, d1, d2 = self._d
        f0, f1, f2 = self._ff
        i0, i1, i2 = self.integral
        torque0 = p0 * e0 + i0 - d0 * a0 + f0 * s0
        torque1 = p1 * e1 + i1 - d1 * a1 + f1 * s1
        torque2 = p2 * e2 + i2 - d2 * a2 + f2 * s2
        if not landed:
            k0, k1, k2 = self._i
            m0, m1, m2 = self._int_limit
            up, down = self.saturated_positive, self.saturated_negative
            self.integral = [
                _integrate(i0, e0, k0, m0, dt_s, up[0], down[0]),
                _integrate(i1, e1, k1, m1, dt_s, up[1], down[1]),
                _integrate(i2, e2, k2, m2, dt_s, up[2], down[2]),
            ]
        # The yaw torque low-pass (rotor acceleration makes high-frequency yaw torque).
        yaw = self._yaw_torque
        yaw += dt_s / (self._yaw_tau_s + dt_s) * (torque2 - yaw)
        self._yaw_torque = yaw
        return torque0, torque1, yaw


def _integrate(
    value: float, error: float, gain: float, limit: float, dt_s: float, saturated_up: bool, saturated_down: bool
) -> float:
    """One axis of RateControl::updateIntegral: the new integrator state."""
    if saturated_up and error > 0.0:
        error = 0.0
    if saturated_down and error < 0.0:
        error = 0.0
    fade = error / I_FACTOR_RATE_RAD_S
    fade = 1.0 - fade * fade
    if fade < 0.0:
        fade = 0.0
    new = value + fade * gain * error * dt_s
    if not math.isfinite(new):  # PX4 keeps the old value then
        return value
    return -limit if new < -limit else (limit if new > limit else new)
