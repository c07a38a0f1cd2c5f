"""The admittance controller (paper eq. 3 / 19): it shapes the reference trajectory Λr.

Per axis of world NED:  M(ẍd − ẍr) + D(ẋd − ẋr) + K(xd − xr) = −f̂.
In position mode it passes the desired trajectory through. When interaction ends the reference is
brought to rest with time constant `brake_time_s` (position and velocity stay continuous), and then
holds where it stopped, which is where the hand left the vehicle.
"""

from __future__ import annotations

import numpy as np

from groundstation.config import AdmittanceConfig
from groundstation.control.position import Reference

STOPPED_M_S = 0.005
BRAKE_ACCEL_MAX_M_S2 = 2.0  # what the position loop can follow without lagging behind
BRAKE_JERK_M_S3 = 15.0  # the braking acceleration builds up, so the vehicle's tilt does not jump


class Admittance:
    def __init__(self, cfg: AdmittanceConfig):
        self.set_params(cfg)
        self.position_ned_m = np.zeros(3)
        self.velocity_ned_m_s = np.zeros(3)
        self.accel_ned_m_s2 = np.zeros(3)
        self.jerk_ned_m_s3: np.ndarray | None = None

    def set_params(self, cfg: AdmittanceConfig) -> None:
        """Change M, D, K at run time; the reference state is kept, so nothing jumps."""
        self.cfg = cfg
        self._m = np.asarray(cfg.mass_kg)
        self._d = np.asarray(cfg.damping_ns_per_m)
        self._k = np.asarray(cfg.stiffness_n_per_m)

    def reset(self, position_ned_m: np.ndarray) -> None:
        self.position_ned_m = np.array(position_ned_m, float)
        self.velocity_ned_m_s = np.zeros(3)
        self.accel_ned_m_s2 = np.zeros(3)
        self.jerk_ned_m_s3 = None

    def track(self, desired: Reference) -> None:
        """Position mode: Λr = Λd."""
        self.position_ned_m = np.array(desired.position_ned_m, float)
        self.velocity_ned_m_s = np.array(desired.velocity_ned_m_s, float)
        self.accel_ned_m_s2 = np.array(desired.accel_ned_m_s2, float)
        self.jerk_ned_m_s3 = desired.jerk_ned_m_s3

    def admit(self, dt_s: float, force_ned_n: np.ndarray, desired: Reference) -> None:
        """Interaction mode: integrate eq. (3) over dt with the estimated force as input."""
        accel = desired.accel_ned_m_s2 + (
            self._d * (desired.velocity_ned_m_s - self.velocity_ned_m_s)
            + self._k * (desired.position_ned_m - self.position_ned_m)
            + force_ned_n
        ) / self._m
        self.jerk_ned_m_s3 = None  # f̂ is noisy: its derivative would only shake the vehicle
        self._integrate(dt_s, accel)

    def brake(self, dt_s: float) -> bool:
        """Bring the reference to rest; True once it has stopped (it then holds still).

        The deceleration is −v/brake_time, bounded, and reached through a bounded jerk: position,
        velocity and acceleration of the reference all stay continuous."""
        if np.all(np.abs(self.velocity_ned_m_s) < STOPPED_M_S):
            self.velocity_ned_m_s[:] = 0.0
            self.accel_ned_m_s2[:] = 0.0
            self.jerk_ned_m_s3 = None
            return True
        target = np.clip(-self.velocity_ned_m_s / self.cfg.brake_time_s, -BRAKE_ACCEL_MAX_M_S2, BRAKE_ACCEL_MAX_M_S2)
        step = BRAKE_JERK_M_S3 * dt_s
        change = np.clip(target - self.accel_ned_m_s2, -step, step)
        self.jerk_ned_m_s3 = change / dt_s if dt_s > 0 else None
        self._integrate(dt_s, self.accel_ned_m_s2 + change)
        return False

    def reference(self, yaw_rad: float) -> Reference:
        return Reference(self.position_ned_m.copy(), self.velocity_ned_m_s.copy(),
                         self.accel_ned_m_s2.copy(), yaw_rad, self.jerk_ned_m_s3)

    def _integrate(self, dt_s: float, accel: np.ndarray) -> None:
        # semi-implicit Euler: stable for the damped mass at any control rate used here
        self.accel_ned_m_s2 = accel
        self.velocity_ned_m_s = self.velocity_ned_m_s + accel * dt_s
        self.position_ned_m = self.position_ned_m + self.velocity_ned_m_s * dt_s
