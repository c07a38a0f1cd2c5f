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


class MinJerkMove:
    """The minimum-jerk move (world NED, m) from a state (position, velocity, acceleration) to rest
    at `goal`: per axis the quintic that matches all six boundary values, so nothing the reference
    gives the controller jumps when it starts or ends. Its duration is the shortest (at least
    MIN_DURATION_S) that keeps the jerk below JERK_LIMIT_M_S3, so the tilt it asks for turns slowly;
    from a hard acceleration (a collision caught while it was being timed as a push) the jerk may be
    larger, in proportion, since a gentle one would first carry the reference far away."""

    JERK_LIMIT_M_S3 = 2.0
    MIN_DURATION_S = 1.0

    def __init__(self, t0_s: float, start_ned_m: np.ndarray, goal_ned_m: np.ndarray, yaw_rad: float,
                 velocity_ned_m_s: np.ndarray | None = None, accel_ned_m_s2: np.ndarray | None = None):
        self.t0_s = t0_s
        self.yaw_rad = yaw_rad
        x0 = np.array(start_ned_m, float)
        v0 = np.zeros(3) if velocity_ned_m_s is None else np.array(velocity_ned_m_s, float)
        a0 = np.zeros(3) if accel_ned_m_s2 is None else np.array(accel_ned_m_s2, float)
        delta = np.asarray(goal_ned_m, float) - x0
        jerk_limit = max(self.JERK_LIMIT_M_S3, 6.0 * float(np.abs(a0).max()))
        T = self.MIN_DURATION_S
        while True:
            c3 = (20 * delta - 12 * v0 * T - 3 * a0 * T * T) / (2 * T**3)
            c4 = (-30 * delta + 16 * v0 * T + 3 * a0 * T * T) / (2 * T**4)
            c5 = (12 * delta - 6 * v0 * T - a0 * T * T) / (2 * T**5)
            # jerk 6c3 + 24c4 t + 60c5 t² is a parabola: its largest |value| is at an end or the vertex
            ends = [np.abs(6 * c3), np.abs(6 * c3 + 24 * c4 * T + 60 * c5 * T * T)]
            with np.errstate(divide="ignore", invalid="ignore"):
                tv = np.where(c5 != 0, -24 * c4 / (120 * c5), 0.0)
            inside = (tv > 0) & (tv < T)
            ends.append(np.where(inside, np.abs(6 * c3 + 24 * c4 * tv + 60 * c5 * tv * tv), 0.0))
            if max(float(e.max()) for e in ends) <= jerk_limit or T > 30.0:
                break
            T *= 1.1
        self.duration_s = T
        self._c = (x0, v0, a0 / 2, c3, c4, c5)

    def done(self, t_s: float) -> bool:
        return t_s - self.t0_s >= self.duration_s

    def at(self, t_s: float) -> Reference:
        t = min(max(t_s - self.t0_s, 0.0), self.duration_s)
        c0, c1, c2, c3, c4, c5 = self._c
        p = c0 + t * (c1 + t * (c2 + t * (c3 + t * (c4 + t * c5))))
        v = c1 + t * (2 * c2 + t * (3 * c3 + t * (4 * c4 + t * 5 * c5)))
        a = 2 * c2 + t * (6 * c3 + t * (12 * c4 + t * 20 * c5))
        j = 6 * c3 + t * (24 * c4 + t * 60 * c5) if t < self.duration_s else np.zeros(3)
        return Reference(p, v, a, self.yaw_rad, j)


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
    """Landed when, for `hold_s` in a row, the controller has run the thrust down and either
    - the vehicle is near the floor it took off from and barely moving vertically, or
    - the floor is seen carrying it: under half the hover thrust it does not sink, and the estimator
      reads an upward external force that makes up the weight the thrust no longer carries.
    The second holds where the pose's height is not the floor's (a GNSS/baro-grade pose that reads
    0.1-0.7 m on the ground, as PX4 SIH's EKF2 does), and the vehicle's own land detector is silent."""

    def __init__(self, floor_z_ned_m: float, hold_s: float = 0.5):
        self.floor_z = floor_z_ned_m
        self.hold_s = hold_s
        self._since: float | None = None

    def update(self, t_s: float, z_ned_m: float, vz_ned_m_s: float, thrust_fraction_of_hover: float,
               upward_force_fraction_of_weight: float = 0.0) -> bool:
        """`upward_force_fraction_of_weight`: the estimated external force up (−f̂_z, NED) over m·g."""
        at_floor = (z_ned_m > self.floor_z - 0.08 and abs(vz_ned_m_s) < 0.1
                    and thrust_fraction_of_hover < 0.8)
        carried = (thrust_fraction_of_hover < 0.5 and abs(vz_ned_m_s) < 0.3
                   and thrust_fraction_of_hover + upward_force_fraction_of_weight > 0.8)
        if not (at_floor or carried):
            self._since = None
            return False
        if self._since is None:
            self._since = t_s
        return t_s - self._since >= self.hold_s
