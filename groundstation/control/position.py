"""Cascaded position / attitude controller (paper Section III-B, generalised to 3D).

The position loop makes the translational error behave as a 2nd-order system (time constant T4,
damping ζ), eq. (10)-(11); the attitude loop makes the attitude error decay as a 1st-order system
(T3), eq. (12). Its outputs are what PX4 accepts in OFFBOARD: mass-normalized collective thrust and
body rates (FRD, rad/s). Beyond the paper: the reference's velocity and acceleration are fed
forward and the estimated external force is cancelled, so that a hand pushing the vehicle feels the
admittance (M, D) rather than M and D plus this loop's lag.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from groundstation import frames
from groundstation.config import ControllerConfig


@dataclass(frozen=True)
class Reference:
    """A point of the reference trajectory Λr, world NED."""

    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    accel_ned_m_s2: np.ndarray
    yaw_rad: float
    jerk_ned_m_s3: np.ndarray | None = None  # given where the reference is smooth (braking)


@dataclass(frozen=True)
class AttitudeRateCommand:
    thrust_m_s2: float  # mass-normalized collective thrust along −body z
    rates_frd_rad_s: np.ndarray
    tilt_rad: float  # tilt of the commanded thrust axis (after limiting)


class PositionController:
    def __init__(self, cfg: ControllerConfig):
        self.cfg = cfg
        t4, zeta = cfg.position_time_constant_s, cfg.position_damping_ratio
        self._kp = 1.0 / t4**2
        self._kd = 2.0 * zeta / t4
        self._tan_tilt = math.tan(math.radians(cfg.max_tilt_deg))
        # yaw is slower than roll/pitch: tilt errors matter for position, yaw errors do not
        self.rate_gain = np.array([1.0, 1.0, 0.0]) / cfg.attitude_time_constant_s
        self.rate_gain[2] = 1.0 / cfg.yaw_time_constant_s
        self._rate_max = np.asarray(cfg.max_body_rate_rad_s)

    def update(
        self,
        ref: Reference,
        position_ned_m: np.ndarray,
        velocity_ned_m_s: np.ndarray,
        q_frd_to_ned: np.ndarray,
        force_ned_n: np.ndarray,
        mass_kg: float,
        torque_rate_frd_rad_s: np.ndarray | None = None,
    ) -> AttitudeRateCommand:
        """One control step. `force_ned_n` is the external force to cancel (zero to not cancel);
        `torque_rate_frd_rad_s` is the steady rate offset an external torque (or a gyro bias) adds
        to the onboard rate loop's response, T2·I⁻¹τ̂, which the command subtracts."""
        accel = self._kp * (ref.position_ned_m - position_ned_m)
        if self.cfg.feedforward:
            accel += self._kd * (ref.velocity_ned_m_s - velocity_ned_m_s) + ref.accel_ned_m_s2
        else:
            accel -= self._kd * velocity_ned_m_s
        if self.cfg.force_compensation:
            accel -= force_ned_n / mass_kg
        # v̇ = g e3 − c R e3 + f/m  ⇒  the thrust axis R e3 must point along g e3 − a_cmd
        axis = frames.GRAVITY_M_S2 * frames.E3 - accel
        axis[2] = max(axis[2], 0.2 * frames.GRAVITY_M_S2)  # never ask to push downwards
        horizontal = math.hypot(axis[0], axis[1])
        limit = axis[2] * self._tan_tilt
        if horizontal > limit:
            axis[:2] *= limit / horizontal
        tilt = math.atan2(min(horizontal, limit), axis[2])
        z_body = frames.body_z_ned(q_frd_to_ned)
        thrust = max(float(axis @ z_body), 0.0)
        q_des = attitude_from_thrust_axis(axis / np.linalg.norm(axis), ref.yaw_rad)
        rates = attitude_rates(q_frd_to_ned, q_des, self.rate_gain)
        if self.cfg.feedforward and ref.jerk_ned_m_s3 is not None:
            rates += tilt_rate_feedforward(q_frd_to_ned, axis, ref.jerk_ned_m_s3)
        if self.cfg.force_compensation and torque_rate_frd_rad_s is not None:
            rates -= torque_rate_frd_rad_s
        rates = np.clip(rates, -self._rate_max, self._rate_max)
        return AttitudeRateCommand(thrust, rates, tilt)


def attitude_from_thrust_axis(z_body_ned: np.ndarray, yaw_rad: float) -> np.ndarray:
    """The attitude whose body z axis is `z_body_ned` (unit, NED) with heading `yaw_rad`."""
    # plain floats: numpy's cross and norm cost ~20 µs each on 3-vectors, this whole function less
    zx, zy, zz = (float(v) for v in z_body_ned)
    cx, cy = math.cos(yaw_rad), math.sin(yaw_rad)  # the course x axis (cx, cy, 0)
    yx, yy, yz = -zz * cy, zz * cx, zx * cy - zy * cx  # y = z × x_course
    n = math.sqrt(yx * yx + yy * yy + yz * yz)
    yx, yy, yz = yx / n, yy / n, yz / n
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx  # x = y × z
    return frames.rotmat_to_quat(np.array([[xx, yx, zx], [xy, yy, zy], [xz, yz, zz]]))


def tilt_rate_feedforward(q: np.ndarray, axis_ned: np.ndarray, jerk_ned_m_s3: np.ndarray) -> np.ndarray:
    """Roll/pitch rates (FRD, rad/s) that turn the thrust axis as fast as the reference's jerk asks:
    the axis is g e3 − a, so it moves with −jerk; its unit vector's rate, seen in the body frame,
    is (ω_y, −ω_x, 0)."""
    norm = np.linalg.norm(axis_ned)
    z = axis_ned / norm
    z_dot = -(jerk_ned_m_s3 - z * (z @ jerk_ned_m_s3)) / norm
    z_dot_body = frames.quat_to_rotmat(q).T @ z_dot
    return np.array([-z_dot_body[1], z_dot_body[0], 0.0])


def attitude_rates(q: np.ndarray, q_des: np.ndarray, gain_frd: np.ndarray) -> np.ndarray:
    """Body rates (FRD, rad/s) that make the attitude error decay with the per-axis gains (1/s)."""
    err = frames.quat_log(frames.quat_mul(frames.quat_conj(q), q_des))
    return gain_frd * err
