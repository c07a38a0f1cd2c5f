"""The desired trajectory Λd of the paper's eq. (3), relative to where it starts (world NED).

A trajectory is `at(t_s) -> Reference` (position, velocity, acceleration, jerk, yaw) for t_s ≥ 0
seconds since it started, its position relative to its start point (so it begins at 0, at rest).
Closed curves are flown on a smoothly warped phase: the phase speed ramps from 0 to 2π/period over
`ramp_s` (a minimum-jerk ramp), so the vehicle starts from hover without a jump in any derivative
and then goes round at the configured period. Waypoints are a clamped cubic spline through
(time, position) pairs (scipy's CubicSpline: zero velocity at both ends), at rest after the last.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.interpolate import CubicSpline

from groundstation.control.position import Reference

ZERO3 = np.zeros(3)


class Hold:
    """No trajectory: the point where it started."""

    def at(self, t_s: float) -> Reference:
        return Reference(ZERO3.copy(), ZERO3.copy(), ZERO3.copy(), 0.0)


class PhaseRamp:
    """φ(t): the phase speed φ' goes 0 → ω over ramp_s on the minimum-jerk profile, then stays ω.
    Returns (φ, φ', φ'', φ''')."""

    def __init__(self, omega_rad_s: float, ramp_s: float):
        self.omega = omega_rad_s
        self.ramp_s = max(ramp_s, 1e-6)

    def at(self, t_s: float) -> tuple[float, float, float, float]:
        w, T = self.omega, self.ramp_s
        if t_s >= T:  # the ramp's phase is ∫ of s(u) = ω T/2 (the quintic is symmetric about u = 1/2)
            return w * (t_s - T) + 0.5 * w * T, w, 0.0, 0.0
        u = max(t_s, 0.0) / T
        s = u**3 * (10 - 15 * u + 6 * u * u)  # min-jerk 0 → 1
        ds = 30 * u * u * (1 - u) ** 2 / T
        dds = 60 * u * (1 - u) * (1 - 2 * u) / T**2
        integral = T * u**4 * (2.5 - 3 * u + u * u)  # ∫0^t s dt
        return w * integral, w * s, w * ds, w * dds


class ClosedCurve:
    """A periodic curve p(φ) (and its φ-derivatives) flown on a PhaseRamp; p(0) = 0."""

    def __init__(self, period_s: float, ramp_s: float):
        self.period_s = period_s
        self.phase = PhaseRamp(2 * math.pi / period_s, ramp_s)

    def shape(self, phi: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def at(self, t_s: float) -> Reference:
        phi, d1, d2, d3 = self.phase.at(t_s)
        p, p1, p2, p3 = self.shape(phi)
        v = p1 * d1
        a = p2 * d1 * d1 + p1 * d2
        j = p3 * d1**3 + 3 * p2 * d1 * d2 + p1 * d3
        return Reference(p, v, a, 0.0, j)


class Circle(ClosedCurve):
    """Round a circle of `radius_m` in the horizontal plane, starting on it (the circle's centre is
    `radius_m` north of the start), counter-clockwise seen from above."""

    def __init__(self, radius_m: float, period_s: float, ramp_s: float):
        super().__init__(period_s, ramp_s)
        self.r = radius_m

    def shape(self, phi):
        r, c, s = self.r, math.cos(phi), math.sin(phi)
        # NED: start at (0, 0); centre at (r, 0): p = (r − r cos φ, −r sin φ) turns counter-clockwise from above
        return (np.array([r - r * c, -r * s, 0.0]), np.array([r * s, -r * c, 0.0]),
                np.array([r * c, r * s, 0.0]), np.array([-r * s, r * c, 0.0]))


class FigureEight(ClosedCurve):
    """A horizontal figure eight through the start: x = a sin φ, y = (b/2) sin 2φ (a lemniscate of
    Gerono, `length_m` = 2a along north, `width_m` = b along east)."""

    def __init__(self, length_m: float, width_m: float, period_s: float, ramp_s: float):
        super().__init__(period_s, ramp_s)
        self.a, self.b = 0.5 * length_m, width_m

    def shape(self, phi):
        a, b = self.a, 0.5 * self.b
        s1, c1, s2, c2 = math.sin(phi), math.cos(phi), math.sin(2 * phi), math.cos(2 * phi)
        return (np.array([a * s1, b * s2, 0.0]), np.array([a * c1, 2 * b * c2, 0.0]),
                np.array([-a * s1, -4 * b * s2, 0.0]), np.array([-a * c1, -8 * b * c2, 0.0]))


class Waypoints:
    """A clamped cubic spline through (t_s, position NED m relative to the start) pairs; the first at
    t = 0 must be the start (0, 0, 0); at rest on the last after its time."""

    def __init__(self, times_s, positions_ned_m):
        t = np.asarray(times_s, float)
        p = np.asarray(positions_ned_m, float)
        self._spline = CubicSpline(t, p, bc_type="clamped", axis=0)
        self._end = float(t[-1])
        self._last = p[-1]

    def at(self, t_s: float) -> Reference:
        if t_s >= self._end:
            return Reference(self._last.copy(), ZERO3.copy(), ZERO3.copy(), 0.0)
        t = max(t_s, 0.0)
        sp = self._spline
        return Reference(sp(t), sp(t, 1), sp(t, 2), 0.0, sp(t, 3))


def from_config(cfg) -> Hold | Circle | FigureEight | Waypoints:
    """The trajectory a [trajectory] config section describes (see config/default.toml)."""
    kind = cfg.kind
    if kind == "none":
        return Hold()
    if kind == "circle":
        return Circle(cfg.radius_m, cfg.period_s, cfg.ramp_s)
    if kind == "figure8":
        return FigureEight(cfg.length_m, cfg.width_m, cfg.period_s, cfg.ramp_s)
    times = [0.0] + [float(w[0]) for w in cfg.waypoints]
    points = [[0.0, 0.0, 0.0]] + [list(map(float, w[1:])) for w in cfg.waypoints]
    return Waypoints(times, points)
