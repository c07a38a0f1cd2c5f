"""The jerk of what the position loop asks, fed forward so that the tilt follows a push without
the attitude loop's lag.

The commanded thrust axis is g e3 − a_cmd, with a_cmd = a_r − f̂/m + feedback (position.py). The
attitude loop turns the vehicle toward that axis with time constant T3, so a push's tilt (the
admittance's a_r = f̂/M and the cancelled −f̂/m change together as the hand's force grows) is
realised T3 late on top of the rate loop's and the motors' lags. Over that lag a vehicle lighter
than M is carried ahead of eq. (3) by the part of the push not yet resisted, and one heavier than M
falls behind: the hand then feels the position loop pulling the vehicle back onto its reference,
as extra damping on a light vehicle and missing damping on a heavy one (docs/felt_dynamics.md).
Feeding the jerk of a_r − f̂/m forward (position._law) turns the thrust axis as
fast as the ask changes. f̂ is noisy, so both derivatives are taken through a first-order filter
(`[controller] jerk_feedforward_filter_s`); a reference with a jerk of its own (braking) gives that
one instead of its derivative. World NED, m/s³.

`[controller] jerk_feedforward` = "auto" (the default) feeds it forward on a vehicle lighter than
the admittance's M on every axis, where it is needed: that vehicle leans against every push (a_r − f̂/m points
against the hand), and without it is carried ahead of eq. (3) while it turns (the 250 g airframe:
felt D +20 %, +6 % with it). On a heavier one it gains a few % of D but its body rates about the
switches pass the 0.5 rad/s they are held to (issue 15), and f̂'s noise, differentiated, doubles
the body-rate noise in hover (docs/felt_dynamics.md has the figures): "auto" leaves it off there.
"""

from __future__ import annotations

import numpy as np


def wanted(mode: str, vehicle_mass_kg: float, admittance_mass_kg) -> tuple[bool, str]:
    """Whether to feed the jerk forward for `[controller] jerk_feedforward` = mode, and why."""
    lightest_m = float(np.min(admittance_mass_kg))
    if mode != "auto":
        return mode == "on", f"jerk feed-forward {mode} (configured)"
    if vehicle_mass_kg < lightest_m:
        return True, (f"jerk feed-forward on: the vehicle ({vehicle_mass_kg:g} kg) is lighter than the admittance's "
                      f"M ({lightest_m:g} kg) and leans against every push")
    return False, f"jerk feed-forward off: the vehicle ({vehicle_mass_kg:g} kg) is not lighter than M ({lightest_m:g} kg)"


class CommandJerk:
    def __init__(self, filter_s: float):
        self.filter_s = filter_s
        self._last: list[float] | None = None  # a_r and −f̂/m of the last tick, 6 floats
        self._rate = [0.0] * 6  # their filtered derivatives

    def reset(self) -> None:
        self._last = None
        self._rate = [0.0] * 6

    def update(self, dt_s: float, accel_ref_ned_m_s2: np.ndarray, cancelled_ned_m_s2: np.ndarray,
               ref_jerk_ned_m_s3: np.ndarray | None) -> np.ndarray:
        """The jerk to feed forward this tick (world NED, m/s³): of the reference (its own if it has
        one) plus of the cancelled acceleration f̂/m taken away (`cancelled_ned_m_s2` = f̂/m)."""
        ax, ay, az = accel_ref_ned_m_s2.tolist()
        cx, cy, cz = cancelled_ned_m_s2.tolist()
        now = [ax, ay, az, -cx, -cy, -cz]
        if self._last is None:
            self._last = now
        elif dt_s > 0.0:
            k = min(dt_s / self.filter_s, 1.0)
            self._rate = [r + k * ((n - p) / dt_s - r) for r, n, p in zip(self._rate, now, self._last)]
            self._last = now
        r = self._rate
        if ref_jerk_ned_m_s3 is None:
            return np.array((r[0] + r[3], r[1] + r[4], r[2] + r[5]))
        jx, jy, jz = ref_jerk_ned_m_s3.tolist()
        return np.array((jx + r[3], jy + r[4], jz + r[5]))
