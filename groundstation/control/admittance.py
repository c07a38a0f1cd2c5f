"""The admittance controller (paper eq. 3 / 19): it shapes the reference trajectory Λr.

Per axis of world NED:  M(ẍd − ẍr) + D(ẋd − ẋr) + K(xd − xr) = −f̂.
In position mode it passes the desired trajectory through. When interaction ends the reference is
brought to rest with time constant `brake_time_s` (position and velocity stay continuous), and then
holds where it stopped, which is where the hand left the vehicle.

The commanded tilt follows what the vehicle is asked to accelerate, so that stays continuous
across a switch. When the admittance starts (at the threshold crossing, see ControlLoop._speculate)
eq. (3) asks at once for f̂/M, 0.6 m/s² at the threshold, where holding the vehicle was cancelling
f̂: what the vehicle is asked (the reference's acceleration less the f̂/m the position controller
cancels) goes there at ENTRY_JERK_M_S3. Braking reaches its deceleration through a bounded jerk
too. Both bound the tilt rate they add to about jerk / g.
"""

from __future__ import annotations

import math

import numpy as np

from groundstation.config import AdmittanceConfig
from groundstation.control.position import Reference

BRAKE_JERK_M_S3 = 3.0  # tilt rate ≲ jerk / g ≈ 0.3 rad/s while stopping
ENTRY_JERK_M_S3 = 3.0  # tilt rate ≲ 0.3 rad/s while entering; slower costs felt mass (the reference lags eq. (3))


class Admittance:
    def __init__(self, cfg: AdmittanceConfig):
        self.set_params(cfg)
        self.position_ned_m = np.zeros(3)
        self.velocity_ned_m_s = np.zeros(3)
        self.accel_ned_m_s2 = np.zeros(3)
        self.jerk_ned_m_s3: np.ndarray | None = None
        self._entering = False  # just after entering: the acceleration still catching up with eq. (3)
        self._asked_ned_m_s2: np.ndarray | None = None  # entering: what is asked of the vehicle, see admit
        self._entry_gap = np.zeros(3)  # its distance from eq. (3) at the entry
        self._stop: Stop | None = None  # the planned stop while braking
        self._stop_t_s = 0.0

    def set_params(self, cfg: AdmittanceConfig) -> None:
        """Change M, D, K at run time; the reference state is kept, so nothing jumps."""
        self.cfg = cfg
        self._m = np.asarray(cfg.mass_kg)
        self._d = np.asarray(cfg.damping_ns_per_m)
        self._k = np.asarray(cfg.stiffness_n_per_m)

    def reset(self, position_ned_m: np.ndarray) -> None:
        self._stop = None
        self.position_ned_m = np.array(position_ned_m, float)
        self.velocity_ned_m_s = np.zeros(3)
        self.accel_ned_m_s2 = np.zeros(3)
        self.jerk_ned_m_s3 = None

    def track(self, desired: Reference) -> None:
        """Position mode: Λr = Λd."""
        self._stop = None
        self.position_ned_m = np.array(desired.position_ned_m, float)
        self.velocity_ned_m_s = np.array(desired.velocity_ned_m_s, float)
        self.accel_ned_m_s2 = np.array(desired.accel_ned_m_s2, float)
        self.jerk_ned_m_s3 = desired.jerk_ned_m_s3

    def begin_interaction(self) -> None:
        """The next admit() steps reach eq. (3) from the reference's present acceleration (_entry)."""
        self._stop = None
        self._entering = True
        self._asked_ned_m_s2 = None

    def admit(self, dt_s: float, force_ned_n: np.ndarray, desired: Reference,
              cancelled_ned_m_s2: np.ndarray | None = None) -> None:
        """Interaction mode: integrate eq. (3) over dt with the estimated force as input (its
        cross-axis leak left out: cross_axis_weights). `cancelled_ned_m_s2` is the acceleration the
        position controller takes away for the same force (f̂/m, world NED), if it does: entering,
        the vehicle is asked for the reference's acceleration less that, and it is that which
        reaches eq. (3) at a bounded jerk (a push still growing already turns the vehicle its way)."""
        ratio = self.cfg.cross_axis_ratio
        if ratio > 0.0:
            force_ned_n = force_ned_n * cross_axis_weights(force_ned_n, ratio)
        accel = desired.accel_ned_m_s2 + (
            self._d * (desired.velocity_ned_m_s - self.velocity_ned_m_s)
            + self._k * (desired.position_ned_m - self.position_ned_m)
            + force_ned_n
        ) / self._m
        if self._entering:
            accel = self._entry(dt_s, accel, np.zeros(3) if cancelled_ned_m_s2 is None else cancelled_ned_m_s2)
        self.jerk_ned_m_s3 = None  # f̂ is noisy: its derivative would only shake the vehicle
        self._integrate(dt_s, accel)

    def _entry(self, dt_s: float, accel: np.ndarray, cancelled: np.ndarray) -> np.ndarray:
        """The reference's acceleration this tick while entering: what it asks of the vehicle
        (accel − cancelled) moves toward eq. (3)'s at ENTRY_JERK_M_S3 until it is there."""
        asked = self.accel_ned_m_s2 - cancelled if self._asked_ned_m_s2 is None else self._asked_ned_m_s2
        gap = accel - cancelled - asked
        if self._asked_ned_m_s2 is None:
            self._entry_gap = gap
        step, size = ENTRY_JERK_M_S3 * dt_s, float(np.linalg.norm(gap))
        # done once caught up, or once eq. (3) has come round to it (a vehicle lighter than M
        # resists a growing push: its own turn, which no smoothing of the entry should delay)
        if size <= step or float(gap @ self._entry_gap) <= 0.0:
            self._entering = False
            return accel
        self._asked_ned_m_s2 = asked + gap * (step / size)
        return self._asked_ned_m_s2 + cancelled

    def brake(self, dt_s: float, desired: Reference) -> bool:
        """Bring the reference to rest relative to the desired trajectory (a hold point: to rest);
        True once it has stopped (its offset from Λd then stays as it is).

        The stop is planned once, from the offset's velocity and acceleration when braking starts
        (see Stop): position, velocity and acceleration stay continuous, the jerk bounded, and the
        reference does not overshoot and come back."""
        if self._stop is None:
            self._stop = Stop(self.position_ned_m - desired.position_ned_m,
                              self.velocity_ned_m_s - desired.velocity_ned_m_s,
                              self.accel_ned_m_s2 - desired.accel_ned_m_s2, self.cfg.brake_time_s)
            self._stop_t_s = 0.0
        self._stop_t_s += dt_s
        e, de, dde, jerk = self._stop.at(self._stop_t_s)
        self.position_ned_m = desired.position_ned_m + e
        self.velocity_ned_m_s = desired.velocity_ned_m_s + de
        self.accel_ned_m_s2 = desired.accel_ned_m_s2 + dde
        self.jerk_ned_m_s3 = jerk if desired.jerk_ned_m_s3 is None else jerk + desired.jerk_ned_m_s3
        if self._stop_t_s >= self._stop.duration_s:
            self._stop = None
            self.jerk_ned_m_s3 = desired.jerk_ned_m_s3
            return True
        return False

    def reference(self, yaw_rad: float, yaw_rate_rad_s: float = 0.0) -> Reference:
        return Reference(self.position_ned_m.copy(), self.velocity_ned_m_s.copy(),
                         self.accel_ned_m_s2.copy(), yaw_rad, self.jerk_ned_m_s3, yaw_rate_rad_s)

    def _integrate(self, dt_s: float, accel: np.ndarray) -> None:
        # semi-implicit Euler: stable for the damped mass at any control rate used here
        self.accel_ned_m_s2 = accel
        self.velocity_ned_m_s = self.velocity_ned_m_s + accel * dt_s
        self.position_ned_m = self.position_ned_m + self.velocity_ned_m_s * dt_s


class Stop:
    """A stop from (p0, v0, a0) (world NED, or an offset from Λd): per axis v(τ) = v0·h00(τ) + T·a0·h10(τ), the cubic
    Hermite basis on τ = t/T, so velocity and acceleration reach zero together at T, at least
    `min_duration_s` and long enough that the jerk stays within BRAKE_JERK_M_S3. Its jerk is linear
    in τ, largest at an end: (6 v0 + 4 T a0)/T² at the start, (6 v0 + 2 T a0)/T² at the end. A
    reference still accelerating along its velocity (a hand that pushed hard until the operator's
    hold) would take long at that jerk, and go far: it may stop three times as sharply."""

    def __init__(self, p0: np.ndarray, v0: np.ndarray, a0: np.ndarray, min_duration_s: float):
        self.p0, self.v0, self.a0 = np.array(p0, float), np.array(v0, float), np.array(a0, float)
        jerk = BRAKE_JERK_M_S3 * (3.0 if float(self.v0 @ self.a0) > 0.0 else 1.0)
        T = max(min_duration_s, 1e-3)
        while self._peak_jerk(T) > jerk and T < 30.0:
            T *= 1.05
        self.duration_s = T

    def _peak_jerk(self, T: float) -> float:
        v0, a0 = self.v0, self.a0
        return float(max(np.abs(6 * v0 + 4 * T * a0).max(), np.abs(6 * v0 + 2 * T * a0).max())) / T**2

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(position, velocity, acceleration, jerk) t_s after the stop began; at rest after its end."""
        T = self.duration_s
        u = min(max(t_s / T, 0.0), 1.0)
        v0, a0 = self.v0, self.a0
        # h00 = 1 − 3u² + 2u³, h10 = u − 2u² + u³, their derivatives and integrals (in u)
        v = v0 * (1 - 3 * u**2 + 2 * u**3) + T * a0 * (u - 2 * u**2 + u**3)
        a = (v0 * (-6 * u + 6 * u**2) + T * a0 * (1 - 4 * u + 3 * u**2)) / T
        j = (v0 * (-6 + 12 * u) + T * a0 * (-4 + 6 * u)) / T**2
        p = self.p0 + T * (v0 * (u - u**3 + 0.5 * u**4) + T * a0 * (0.5 * u**2 - 2 * u**3 / 3 + 0.25 * u**4))
        return p, v, a, j


def cross_axis_weights(force_ned_n: np.ndarray, ratio: float) -> np.ndarray:
    """How much of f̂ (world NED) the admittance takes, per axis: its horizontal part (x, y as one
    vector: pushes in every horizontal direction alike) and its vertical part each 0 while under
    `ratio` of |f̂|, 1 from twice that, linear between (continuous in f̂: no step in the reference).
    A hand pushing sideways then does not move it up or down with whatever small vertical force the
    estimate leaks (nor a vertical push sideways); a push up and sideways keeps both parts."""
    fx, fy, fz = force_ned_n.tolist()
    horizontal, vertical = math.hypot(fx, fy), abs(fz)
    norm = math.hypot(horizontal, vertical)
    if norm == 0.0:
        return np.ones(3)
    wh = min(max((horizontal / norm - ratio) / ratio, 0.0), 1.0)
    wv = min(max((vertical / norm - ratio) / ratio, 0.0), 1.0)
    return np.array((wh, wh, wv))
