"""Take-off and landing as shapes of the desired trajectory Λd, and touchdown detection."""

from __future__ import annotations

import math

import numpy as np

from groundstation.control.position import Reference

ACCEL_LIMIT_M_S2 = 1.0  # gentle: take-off and landing are not where the vehicle should be agile


class Ramp:
    """A straight-line trapezoidal-velocity move from `start` to `goal` (world NED, m)."""

    def __init__(self, t0_s: float, start_ned_m: np.ndarray, goal_ned_m: np.ndarray,
                 speed_m_s: float, yaw_rad: float):
        self.t0_s = t0_s
        self.start = np.asarray(start_ned_m, float)
        delta = np.asarray(goal_ned_m, float) - self.start
        self.length_m = float(np.linalg.norm(delta))
        self.direction = delta / self.length_m if self.length_m > 0 else np.zeros(3)
        self.yaw_rad = yaw_rad
        a = ACCEL_LIMIT_M_S2
        # short moves never reach full speed: triangle profile
        self.v_peak = min(speed_m_s, math.sqrt(a * self.length_m))
        self.t_acc = self.v_peak / a
        self.t_cruise = (self.length_m - self.v_peak * self.t_acc) / self.v_peak if self.v_peak > 0 else 0.0
        self.duration_s = 2 * self.t_acc + self.t_cruise

    def done(self, t_s: float) -> bool:
        return t_s - self.t0_s >= self.duration_s

    def at(self, t_s: float) -> Reference:
        t = min(max(t_s - self.t0_s, 0.0), self.duration_s)
        a = ACCEL_LIMIT_M_S2
        if t < self.t_acc:
            s, v, acc = 0.5 * a * t * t, a * t, a
        elif t < self.t_acc + self.t_cruise:
            s, v, acc = 0.5 * self.v_peak * self.t_acc + self.v_peak * (t - self.t_acc), self.v_peak, 0.0
        elif t < self.duration_s:
            r = self.duration_s - t
            s, v, acc = self.length_m - 0.5 * a * r * r, a * r, -a
        else:
            s, v, acc = self.length_m, 0.0, 0.0
        return Reference(self.start + s * self.direction, v * self.direction,
                         acc * self.direction, self.yaw_rad)


class Descent:
    """Descend at constant speed until touchdown: the reference keeps going below the floor, so the
    position loop reduces thrust and the vehicle settles on whatever the floor really is."""

    def __init__(self, t0_s: float, start_ned_m: np.ndarray, speed_m_s: float, yaw_rad: float):
        self.t0_s = t0_s
        self.start = np.asarray(start_ned_m, float)
        self.speed_m_s = speed_m_s
        self.yaw_rad = yaw_rad

    def at(self, t_s: float) -> Reference:
        t = max(t_s - self.t0_s, 0.0)
        # ramp the speed up over 1 s so the reference is smooth at the start of the descent
        ramp = min(t, 1.0)
        s = self.speed_m_s * (t - 0.5 * ramp if t >= 1.0 else 0.5 * t * t)
        v = self.speed_m_s * ramp
        return Reference(self.start + np.array([0.0, 0.0, s]), np.array([0.0, 0.0, v]),
                         np.array([0.0, 0.0, self.speed_m_s if t < 1.0 else 0.0]), self.yaw_rad)


class TouchdownDetector:
    """Landed when the vehicle is near the floor it took off from, barely moving vertically, and the
    controller has run the thrust down — for `hold_s` in a row."""

    def __init__(self, floor_z_ned_m: float, hold_s: float = 0.5):
        self.floor_z = floor_z_ned_m
        self.hold_s = hold_s
        self._since: float | None = None

    def update(self, t_s: float, z_ned_m: float, vz_ned_m_s: float, thrust_fraction_of_hover: float) -> bool:
        resting = (z_ned_m > self.floor_z - 0.08 and abs(vz_ned_m_s) < 0.1
                   and thrust_fraction_of_hover < 0.8)
        if not resting:
            self._since = None
            return False
        if self._since is None:
            self._since = t_s
        return t_s - self._since >= self.hold_s
