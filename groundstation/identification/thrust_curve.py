"""The vehicle's collective thrust as a function of the normalized command u (0..1) the ground
station sends in SET_ATTITUDE_TARGET.

PX4 maps u to each motor's output signal s through its THR_MDL_FAC model (rel_thrust = k s² +
(1 − k) s, solved for s), so that thrust is linear in u *if* THR_MDL_FAC describes the motors. It
often does not (PX4's default 0 on motors whose thrust goes with ω² is the common case). The
motors' true curve is modelled in the same family with its own factor, the motor factor:
thrust ∝ h(s) = k_m s² + (1 − k_m) s. So the mass-normalized collective acceleration is

    c(u) = g · h(s(u)) / h(s(u_h))     (m/s², along −body z)

with u_h the hover command. k_m = THR_MDL_FAC means "PX4 is right" and c is linear in u (what the
ground station assumed before it was identified); k_m is identified in flight where PX4 is wrong.
"""

from __future__ import annotations

import math

from groundstation.frames import GRAVITY_M_S2


def signal_of(u: float, factor: float) -> float:
    """PX4's THR_MDL_FAC inversion: the output signal s in [0, 1] for the relative thrust u."""
    u = min(max(u, 0.0), 1.0)
    if factor <= 1e-9:
        return u
    return (-(1.0 - factor) + math.sqrt((1.0 - factor) ** 2 + 4.0 * factor * u)) / (2.0 * factor)


def thrust_of(s: float, factor: float) -> float:
    """The family's relative thrust for a signal s: factor·s² + (1 − factor)·s."""
    return factor * s * s + (1.0 - factor) * s


class ThrustCurve:
    def __init__(self, hover_thrust: float, px4_factor: float = 0.0, motor_factor: float | None = None):
        self.px4_factor = px4_factor  # THR_MDL_FAC as the vehicle has it
        self.motor_factor = px4_factor if motor_factor is None else motor_factor
        self.set_hover(hover_thrust)

    @property
    def linear(self) -> bool:
        """Thrust proportional to u: the motor factor is PX4's."""
        return abs(self.motor_factor - self.px4_factor) < 1e-12

    def set_hover(self, hover_thrust: float) -> None:
        self.hover_thrust = hover_thrust
        self._h_hover = self._h(hover_thrust)

    def set_motor_factor(self, motor_factor: float) -> None:
        """A new motor factor, keeping the hover command (the curve is re-scaled through it)."""
        self.motor_factor = min(max(motor_factor, 0.0), 1.0)
        self._h_hover = self._h(self.hover_thrust)

    def _h(self, u: float) -> float:
        if self.linear:
            return u
        return thrust_of(signal_of(u, self.px4_factor), self.motor_factor)

    def accel_m_s2(self, u: float) -> float:
        """Mass-normalized collective thrust (m/s²) for the command u."""
        return GRAVITY_M_S2 * self._h(u) / self._h_hover

    def gain_m_s2(self, u: float, du: float = 1e-4) -> float:
        """d accel / du at u (m/s² per unit of command)."""
        return (self.accel_m_s2(min(u + du, 1.0)) - self.accel_m_s2(max(u - du, 0.0))) / (
            min(u + du, 1.0) - max(u - du, 0.0))

    def command(self, accel_m_s2: float) -> float:
        """The command u in [0, 1] that gives this mass-normalized thrust (the inverse of accel_m_s2)."""
        target = max(accel_m_s2, 0.0) * self._h_hover / GRAVITY_M_S2
        if self.linear:
            return min(target, 1.0)
        # h(s(u)) = target: s from the motor curve, then u = PX4's relative thrust of that s
        s = signal_of(target, self.motor_factor)
        return min(thrust_of(s, self.px4_factor), 1.0)

    def hover_for(self, u: float, accel_m_s2: float) -> float:
        """The hover command of this curve's shape that makes command u give `accel_m_s2`."""
        return self._inverse_h(self._h(u) * GRAVITY_M_S2 / accel_m_s2)

    def _inverse_h(self, h: float) -> float:
        if self.linear:
            return h
        return thrust_of(signal_of(h, self.motor_factor), self.px4_factor)

    def describe(self) -> str:
        if self.linear:
            return f"linear in the command (THR_MDL_FAC {self.px4_factor:g} taken as right), hover {self.hover_thrust:.3f}"
        return (f"motor factor {self.motor_factor:.2f} through THR_MDL_FAC {self.px4_factor:g}, "
                f"hover {self.hover_thrust:.3f}, gain at hover {self.gain_m_s2(self.hover_thrust):.1f} m/s² per unit")
