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
from numba import njit
from numba.extending import register_jitable

from groundstation import frames, jitcache
from groundstation.config import ControllerConfig

jitcache.forget_if_changed(__file__, (frames.__file__,))  # _law compiles frames' float helpers in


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
        self._gains = np.array([self._kp, self._kd, self._tan_tilt, *self.rate_gain,
                                *np.broadcast_to(self._rate_max, 3)], dtype=np.float64)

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
        torque = torque_rate_frd_rad_s is not None
        jerk = ref.jerk_ned_m_s3 is not None
        thrust, wx, wy, wz, tilt = _law(
            _vec(position_ned_m), _vec(velocity_ned_m_s), _vec(q_frd_to_ned), _vec(ref.position_ned_m),
            _vec(ref.velocity_ned_m_s), _vec(ref.accel_ned_m_s2), _vec(ref.jerk_ned_m_s3) if jerk else _ZERO3,
            _vec(force_ned_n), _vec(torque_rate_frd_rad_s) if torque else _ZERO3, float(ref.yaw_rad),
            float(ref.yaw_rate_rad_s), float(mass_kg), self._gains, self.cfg.feedforward,
            self.cfg.force_compensation, jerk, torque)
        return AttitudeRateCommand(thrust, np.array((wx, wy, wz)), tilt)


_ZERO3 = np.zeros(3)


def _vec(v) -> np.ndarray:
    """A vector as the float64 array _law takes (a no-op for one already)."""
    return v if type(v) is np.ndarray and v.dtype == np.float64 else np.asarray(v, dtype=np.float64)


@register_jitable
def _thrust_axis_frame(zx, zy, zz, yaw_rad):
    """The rotation body FRD → world NED (its nine entries row by row) whose body z axis is the unit
    (zx, zy, zz) and whose heading is yaw_rad (plain floats: numpy's cross and norm cost ~20 µs each
    on 3-vectors; callable from _law, compiled)."""
    cx, cy = math.cos(yaw_rad), math.sin(yaw_rad)  # the course x axis (cx, cy, 0)
    yx, yy, yz = -zz * cy, zz * cx, zx * cy - zy * cx  # y = z × x_course
    n = math.sqrt(yx * yx + yy * yy + yz * yz)
    yx, yy, yz = yx / n, yy / n, yz / n
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx  # x = y × z
    return xx, yx, zx, xy, yy, zy, xz, yz, zz


# The law of PositionController.update, compiled: the formulas of the numpy forms below
# (attitude_from_thrust_axis, attitude_rates, tilt_rate_feedforward) in floats, in the same order
# (tests/control/test_position.py holds the two together). In Python on floats it was ~15 µs a
# tick, most of it the interpreter; compiled, the call costs more than its arithmetic.
@njit("UniTuple(f8, 5)(f8[:], f8[:], f8[:], f8[:], f8[:], f8[:], f8[:], f8[:], f8[:], f8, f8, f8, f8[::1],"
      " b1, b1, b1, b1)", cache=True, error_model="numpy")
def _law(p, v, q, rp, rv, ra, jerk, force, torque_rate, yaw, yaw_rate, mass, gains, feedforward,
         force_compensation, has_jerk, has_torque_rate):
    """(thrust m/s², body rates FRD rad/s (3 floats), tilt rad); gains = (kp, kd, tan(max tilt),
    the three rate gains, the three rate limits)."""
    kp, kd, tan_tilt, g = gains[0], gains[1], gains[2], frames.GRAVITY_M_S2
    ax, ay, az = kp * (rp[0] - p[0]), kp * (rp[1] - p[1]), kp * (rp[2] - p[2])
    if feedforward:
        ax += kd * (rv[0] - v[0]) + ra[0]
        ay += kd * (rv[1] - v[1]) + ra[1]
        az += kd * (rv[2] - v[2]) + ra[2]
    else:
        ax -= kd * v[0]
        ay -= kd * v[1]
        az -= kd * v[2]
    if force_compensation:
        ax -= force[0] / mass
        ay -= force[1] / mass
        az -= force[2] / mass
    # v̇ = g e3 − c R e3 + f/m  ⇒  the thrust axis R e3 must point along g e3 − a_cmd
    nx, ny, nz = 0.0 - ax, 0.0 - ay, g - az
    nz = max(nz, 0.2 * g)  # never ask to push downwards
    horizontal = math.hypot(nx, ny)
    limit = nz * tan_tilt
    if horizontal > limit:
        nx *= limit / horizontal
        ny *= limit / horizontal
    tilt = math.atan2(min(horizontal, limit), nz)
    w, x, y, z = q[0], q[1], q[2], q[3]
    zbx, zby, zbz = 2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)  # frames.body_z_ned
    thrust = max(nx * zbx + ny * zby + nz * zbz, 0.0)
    norm = math.sqrt(nx * nx + ny * ny + nz * nz)
    zx, zy, zz = nx / norm, ny / norm, nz / norm
    q_des = frames.rotmat_to_quat_f(*_thrust_axis_frame(zx, zy, zz, yaw))  # attitude_from_thrust_axis
    ex, ey, ez = frames.quat_log_f(frames.quat_mul_f((w, -x, -y, -z), q_des))  # attitude_rates
    wx, wy, wz = gains[3] * ex, gains[4] * ey, gains[5] * ez
    if feedforward:  # a turning yaw reference: its rate (world down ≈ body z near hover)
        wz += yaw_rate
    if feedforward and has_jerk:  # tilt_rate_feedforward
        jx, jy, jz = jerk[0], jerk[1], jerk[2]
        along = zx * jx + zy * jy + zz * jz
        tx, ty, tz = -(jx - zx * along) / norm, -(jy - zy * along) / norm, -(jz - zz * along) / norm
        # R(q)ᵀ z_dot: the columns of R (frames.quat_to_rotmat) dotted with z_dot
        bx = (1 - 2 * (y * y + z * z)) * tx + 2 * (x * y + w * z) * ty + 2 * (x * z - w * y) * tz
        by = 2 * (x * y - w * z) * tx + (1 - 2 * (x * x + z * z)) * ty + 2 * (y * z + w * x) * tz
        wx, wy = wx - by, wy + bx
    if force_compensation and has_torque_rate:
        wx, wy, wz = wx - torque_rate[0], wy - torque_rate[1], wz - torque_rate[2]
    mx, my, mz = gains[6], gains[7], gains[8]
    return thrust, min(max(wx, -mx), mx), min(max(wy, -my), my), min(max(wz, -mz), mz), tilt



def attitude_from_thrust_axis(z_body_ned: np.ndarray, yaw_rad: float) -> np.ndarray:
    """The attitude whose body z axis is `z_body_ned` (unit, NED) with heading `yaw_rad`."""
    zx, zy, zz = (float(v) for v in z_body_ned)
    return frames.rotmat_to_quat(np.array(_thrust_axis_frame(zx, zy, zz, float(yaw_rad))).reshape(3, 3))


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
