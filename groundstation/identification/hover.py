"""The hover command tracked during take-off, before the hover calibration: PX4's MPC_THR_HOVER is
only a starting value and may be far off (a vehicle carrying a load, a heavy frame on light
props), and a thrust model 60 % off makes the take-off itself oscillate.

Once the vehicle is off the floor, the vertical force estimate holds what the thrust model gets
wrong: f̂_z = m·(c_model(u) − c_true(u)) (NED, z down; u the commanded thrust). The hover command
that makes the model right at u is the curve's `hover_for(u, c_model(u) − f̂_z/m)`; the tracker
moves towards it with a first-order time constant, and hands back how much of f̂_z each step
explained, so the caller moves it out of the force states (no transient, as the calibration does).
"""

from __future__ import annotations

import math

TIME_CONSTANT_S = 0.5
MAX_STEP_PER_S = 0.3  # of the command range per second: a wild estimate cannot throw the hover about


class HoverTracker:
    def __init__(self, curve, time_constant_s: float = TIME_CONSTANT_S):
        self.curve = curve
        self.time_constant_s = time_constant_s

    def update(self, dt_s: float, thrust_norm: float, force_z_ned_n: float, mass_kg: float,
               limits: tuple[float, float]) -> float:
        """Move the curve's hover command one step; returns the force (N, NED z) the new model now
        explains, to be taken out of the estimate."""
        if dt_s <= 0.0:
            return 0.0
        c = self.curve
        before = c.accel_m_s2(thrust_norm)
        truly = before - force_z_ned_n / mass_kg
        if truly <= 0.0:
            return 0.0
        target = c.hover_for(thrust_norm, truly)
        gain = -math.expm1(-dt_s / self.time_constant_s)
        step = max(min(gain * (target - c.hover_thrust), MAX_STEP_PER_S * dt_s), -MAX_STEP_PER_S * dt_s)
        c.set_hover(min(max(c.hover_thrust + step, limits[0]), limits[1]))
        return mass_kg * (c.accel_m_s2(thrust_norm) - before)
