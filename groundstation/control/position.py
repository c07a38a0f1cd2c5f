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
    yaw_rate_rad_s: float = 0.0  # of the yaw reference (yaw admittance), fed forward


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
        self._rate_gain_f = tuple(self.rate_gain.tolist())
        self._rate_max_f = tuple(float(v) for v in np.broadcast_to(self._rate_max, 3))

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
        # plain floats throughout (the formulas of the numpy forms below, in the same order): on
        # 3-vectors each numpy operation costs ~1 µs, more than its arithmetic, and this runs at the
        # control rate for every vehicle of a fleet
        cfg, kp, kd, g = self.cfg, self._kp, self._kd, frames.GRAVITY_M_S2
        px, py, pz = _floats(position_ned_m)
        rx, ry, rz = _floats(ref.position_ned_m)
        ax, ay, az = kp * (rx - px), kp * (ry - py), kp * (rz - pz)
        if cfg.feedforward:
            (rvx, rvy, rvz), (rax, ray, raz) = _floats(ref.velocity_ned_m_s), _floats(ref.accel_ned_m_s2)
            vx, vy, vz = _floats(velocity_ned_m_s)
            ax += kd * (rvx - vx) + rax
            ay += kd * (rvy - vy) + ray
            az += kd * (rvz - vz) + raz
        else:
            vx, vy, vz = _floats(velocity_ned_m_s)
            ax -= kd * vx
            ay -= kd * vy
            az -= kd * vz
        if cfg.force_compensation:
            fx, fy, fz = _floats(force_ned_n)
            ax -= fx / mass_kg
            ay -= fy / mass_kg
            az -= fz / mass_kg
        # v̇ = g e3 − c R e3 + f/m  ⇒  the thrust axis R e3 must point along g e3 − a_cmd
        nx, ny, nz = 0.0 - ax, 0.0 - ay, g - az
        nz = max(nz, 0.2 * g)  # never ask to push downwards
        horizontal = math.hypot(nx, ny)
        limit = nz * self._tan_tilt
        if horizontal > limit:
            nx *= limit / horizontal
            ny *= limit / horizontal
        tilt = math.atan2(min(horizontal, limit), nz)
        q = _floats(q_frd_to_ned)
        w, x, y, z = q
        zbx, zby, zbz = 2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)  # frames.body_z_ned
        thrust = max(nx * zbx + ny * zby + nz * zbz, 0.0)
        norm = math.sqrt(nx * nx + ny * ny + nz * nz)
        q_des = _attitude_from_thrust_axis_f(nx / norm, ny / norm, nz / norm, ref.yaw_rad)
        ex, ey, ez = frames.quat_log_f(frames.quat_mul_f((w, -x, -y, -z), q_des))  # attitude_rates
        gx, gy, gz = self._rate_gain_f
        wx, wy, wz = gx * ex, gy * ey, gz * ez
        if cfg.feedforward:  # a turning yaw reference: its rate (world down ≈ body z near hover)
            wz += ref.yaw_rate_rad_s
        if cfg.feedforward and ref.jerk_ned_m_s3 is not None:
            fx, fy, fz = _tilt_rate_feedforward_f(q, nx, ny, nz, norm, _floats(ref.jerk_ned_m_s3))
            wx, wy, wz = wx + fx, wy + fy, wz + fz
        if cfg.force_compensation and torque_rate_frd_rad_s is not None:
            tx, ty, tz = _floats(torque_rate_frd_rad_s)
            wx, wy, wz = wx - tx, wy - ty, wz - tz
        mx, my, mz = self._rate_max_f
        rates = np.array((min(max(wx, -mx), mx), min(max(wy, -my), my), min(max(wz, -mz), mz)))
        return AttitudeRateCommand(thrust, rates, tilt)


def _floats(v) -> list[float]:
    """A vector as Python floats (ndarray.tolist() is the fast way; anything else element-wise)."""
    return v.tolist() if type(v) is np.ndarray and v.dtype == np.float64 else [float(c) for c in v]



def _attitude_from_thrust_axis_f(zx: float, zy: float, zz: float, yaw_rad: float) -> tuple:
    """attitude_from_thrust_axis on floats, the quaternion as a 4-tuple."""
    cx, cy = math.cos(yaw_rad), math.sin(yaw_rad)  # the course x axis (cx, cy, 0)
    yx, yy, yz = -zz * cy, zz * cx, zx * cy - zy * cx  # y = z × x_course
    n = math.sqrt(yx * yx + yy * yy + yz * yz)
    yx, yy, yz = yx / n, yy / n, yz / n
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx  # x = y × z
    return frames.rotmat_to_quat_f(xx, yx, zx, xy, yy, zy, xz, yz, zz)


def _tilt_rate_feedforward_f(q, nx: float, ny: float, nz: float, norm: float, jerk) -> tuple:
    """tilt_rate_feedforward on floats: q a 4-sequence, the axis (nx, ny, nz) of length `norm`."""
    jx, jy, jz = jerk
    zx, zy, zz = nx / norm, ny / norm, nz / norm
    along = zx * jx + zy * jy + zz * jz
    dx, dy, dz = -(jx - zx * along) / norm, -(jy - zy * along) / norm, -(jz - zz * along) / norm
    w, x, y, z = q
    # R(q)ᵀ z_dot: the columns of R (frames.quat_to_rotmat) dotted with z_dot
    bx = (1 - 2 * (y * y + z * z)) * dx + 2 * (x * y + w * z) * dy + 2 * (x * z - w * y) * dz
    by = 2 * (x * y - w * z) * dx + (1 - 2 * (x * x + z * z)) * dy + 2 * (y * z + w * x) * dz
    return (-by, bx, 0.0)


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
