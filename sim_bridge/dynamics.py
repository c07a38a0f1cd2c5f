"""Quadrotor rigid body of the paper (eqs. 1-7) in full 3D; pure and clock-injected, no I/O.

Frames: position and velocity in world NED (m, m/s; z > 0 would be below the floor), attitude as the
rotation matrix R from body FRD to world NED (v_ned = R v_frd), body rates and torques in FRD.

    m v' = m g e3 + R (0, 0, -F) + f_ext - drag v          (eq. 1 with an external force)
    R'   = R [w]x                                          (eq. 2)
    I w' = tau + tau_ext - w x I w                         (eq. 5 in 3D)
    F', tau' = (cmd - state) / T1                          (eq. 6: motor lag)
    tau_cmd  = I (w_cmd - (w + gyro_bias)) / T2            (eq. 7: onboard rate loop, biased gyro)

Fixed-step integration at `physics_rate_hz`: semi-implicit Euler for translation and body rates, the
exact exponential for the attitude and the exact discretisation of the first-order lags. The floor
(z = 0) is a contact: the body rests on it until thrust lifts it, never falls through; while resting
its horizontal velocity and body rates are zero and its attitude level (yaw kept). The floor's force
is reported apart (`ground_force_ned_n`): it is not part of the scenario's external force.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from sim_bridge.params import VehicleParams

GRAVITY_M_S2 = 9.80665
# Rodrigues' formula keeps R orthonormal to rounding; re-orthonormalising now and then stops the
# rounding from accumulating over hours of simulated flight.
_REORTHONORMALISE_EVERY_STEPS = 1000


def thrust_n_from_norm(params: VehicleParams, thrust_norm: float) -> float:
    """True collective thrust (N) for a normalized command u in [0, 1] (PX4 THR_MDL_FAC model)."""
    u = min(max(thrust_norm, 0.0), 1.0)
    k = params.thrust_model_factor
    return params.thrust_efficiency * params.max_thrust_n * ((1.0 - k) * u + k * u * u)


def true_hover_thrust_norm(params: VehicleParams) -> float:
    """The normalized command that truly hovers (differs from MPC_THR_HOVER through the efficiency)."""
    f_n = params.mass_kg * GRAVITY_M_S2 / (params.thrust_efficiency * params.max_thrust_n)
    k = params.thrust_model_factor
    if k == 0.0:
        return f_n
    # Solve k u^2 + (1 - k) u - f_n = 0 for the positive root.
    return (-(1.0 - k) + math.sqrt((1.0 - k) ** 2 + 4.0 * k * f_n)) / (2.0 * k)


def _rotate(r: list[float], wx: float, wy: float, wz: float, dt_s: float) -> list[float]:
    """R exp([w dt]x) on a row-major 3x3 (Rodrigues); plain floats, as this runs every step."""
    angle_rad = math.sqrt(wx * wx + wy * wy + wz * wz) * dt_s
    if angle_rad < 1e-12:
        return r
    s = dt_s / angle_rad
    kx, ky, kz = wx * s, wy * s, wz * s
    sn, c1 = math.sin(angle_rad), 1.0 - math.cos(angle_rad)
    e00, e01, e02 = 1.0 - c1 * (ky * ky + kz * kz), -sn * kz + c1 * kx * ky, sn * ky + c1 * kx * kz
    e10, e11, e12 = sn * kz + c1 * kx * ky, 1.0 - c1 * (kx * kx + kz * kz), -sn * kx + c1 * ky * kz
    e20, e21, e22 = -sn * ky + c1 * kx * kz, sn * kx + c1 * ky * kz, 1.0 - c1 * (kx * kx + ky * ky)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    return [
        r00 * e00 + r01 * e10 + r02 * e20, r00 * e01 + r01 * e11 + r02 * e21, r00 * e02 + r01 * e12 + r02 * e22,
        r10 * e00 + r11 * e10 + r12 * e20, r10 * e01 + r11 * e11 + r12 * e21, r10 * e02 + r11 * e12 + r12 * e22,
        r20 * e00 + r21 * e10 + r22 * e20, r20 * e01 + r21 * e11 + r22 * e21, r20 * e02 + r21 * e12 + r22 * e22,
    ]  # fmt: skip


def rotate_body(r_frd_to_ned: np.ndarray, rate_frd_rad_s: Sequence[float], dt_s: float) -> np.ndarray:
    """R exp([w dt]x): the attitude after turning at constant body rate w (FRD) for dt (eq. 2, exact)."""
    wx, wy, wz = (float(v) for v in rate_frd_rad_s)
    return np.array(_rotate([float(v) for v in np.ravel(r_frd_to_ned)], wx, wy, wz, dt_s)).reshape(3, 3)


def _vec(values: Sequence[float]) -> list[float]:
    return [float(values[0]), float(values[1]), float(values[2])]


def quat_wxyz_from_matrix(r: Sequence[float]) -> tuple[float, float, float, float]:
    """The unit quaternion (w, x, y, z), w >= 0, of a row-major 3x3 rotation matrix.

    Plain floats: scipy's algorithm (the largest of the diagonal and the trace picks the formula)
    without its ~50 us of overhead per call; agrees with `Rotation.from_matrix(..).as_quat(canonical=True)`
    to rounding.
    """
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = r
    trace = m00 + m11 + m22
    if m00 >= m11 and m00 >= m22 and m00 >= trace:
        x, y, z, w = 1.0 - trace + 2.0 * m00, m10 + m01, m20 + m02, m21 - m12
    elif m11 >= m22 and m11 >= trace:
        x, y, z, w = m01 + m10, 1.0 - trace + 2.0 * m11, m21 + m12, m02 - m20
    elif m22 >= trace:
        x, y, z, w = m02 + m20, m12 + m21, 1.0 - trace + 2.0 * m22, m10 - m01
    else:
        x, y, z, w = m21 - m12, m02 - m20, m10 - m01, 1.0 + trace
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if w < 0.0 or (w == 0.0 and (x < 0.0 or (x == 0.0 and (y < 0.0 or (y == 0.0 and z < 0.0))))):
        n = -n
    return (w / n, x / n, y / n, z / n)


class Quadrotor:
    """The simulated vehicle's true state and physics (world NED, body FRD, SI units).

    The step works on plain floats (numpy costs ~1 us per operation on 3-vectors, which would
    dominate a 1 kHz loop) with the parameters cached as floats; the properties hand out numpy
    copies. The commanded thrust (N) is computed when the command changes, not every step.
    """

    def __init__(
        self,
        params: VehicleParams,
        position_ned_m: Sequence[float] = (0.0, 0.0, 0.0),
        yaw_rad: float = 0.0,
        thrust_n: float = 0.0,
    ) -> None:
        self.params = params
        self.dt_s = 1.0 / params.physics_rate_hz
        self._lag_gain = 1.0 - math.exp(-self.dt_s / params.motor_time_constant_s)
        self._inertia = tuple(float(v) for v in params.inertia_kg_m2)
        self._gyro_bias = tuple(float(v) for v in params.gyro_bias_rad_s)
        self._rate_t2_s = float(params.rate_time_constant_s)
        self._mass_kg = float(params.mass_kg)
        self._drag = float(params.drag_coefficient_n_per_m_s)
        self._thrust_target_n = thrust_n_from_norm(params, 0.0)
        self.t_s = 0.0
        self.steps = 0
        self._p = _vec(position_ned_m)
        self._v = [0.0, 0.0, 0.0]
        self._a = [0.0, 0.0, 0.0]
        self._r = [float(v) for v in Rotation.from_euler("z", yaw_rad).as_matrix().ravel()]
        self._w = [0.0, 0.0, 0.0]
        self.thrust_n = float(thrust_n)
        self._tau = [0.0, 0.0, 0.0]
        self._f_ground = [0.0, 0.0, 0.0]
        self.on_ground = self._p[2] >= 0.0
        if self.on_ground:
            self._p[2] = 0.0
        self._thrust_norm_cmd = 0.0
        self._rate_cmd: list[float] | None = None
        self._f_ext = [0.0, 0.0, 0.0]
        self._tau_ext = [0.0, 0.0, 0.0]
        self._time_left_s = 0.0

    # --- inputs -------------------------------------------------------------------------------
    def set_command(self, thrust_norm: float, rate_cmd_frd_rad_s: Sequence[float] | None) -> None:
        """Normalized collective thrust u in [0, 1] and commanded body rates (FRD, rad/s).

        `rate_cmd_frd_rad_s=None` means the rate loop is off (disarmed): no torque is commanded.
        """
        self.thrust_norm_cmd = min(max(float(thrust_norm), 0.0), 1.0)
        self._rate_cmd = None if rate_cmd_frd_rad_s is None else _vec(rate_cmd_frd_rad_s)

    @property
    def thrust_norm_cmd(self) -> float:
        """The normalized collective thrust command reaching the motors, 0..1."""
        return self._thrust_norm_cmd

    @thrust_norm_cmd.setter
    def thrust_norm_cmd(self, value: float) -> None:
        self._thrust_norm_cmd = value
        self._thrust_target_n = thrust_n_from_norm(self.params, value)

    def set_external(self, force_ned_n: Sequence[float], torque_frd_nm: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        """External force (world NED, N) and torque (body FRD, N m), held until changed."""
        self._f_ext = _vec(force_ned_n)
        self._tau_ext = _vec(torque_frd_nm)

    # --- state (copies) -----------------------------------------------------------------------
    @property
    def position_ned_m(self) -> np.ndarray:
        return np.array(self._p)

    @property
    def velocity_ned_m_s(self) -> np.ndarray:
        return np.array(self._v)

    @property
    def accel_ned_m_s2(self) -> np.ndarray:
        """True acceleration (world NED): the velocity change of the last step over dt."""
        return np.array(self._a)

    @property
    def r_frd_to_ned(self) -> np.ndarray:
        """Rotation matrix body FRD -> world NED (v_ned = R v_frd)."""
        return np.array(self._r).reshape(3, 3)

    @property
    def attitude(self) -> Rotation:
        """Rotation body FRD -> world NED."""
        return Rotation.from_matrix(self.r_frd_to_ned, assume_valid=True)

    @property
    def rate_frd_rad_s(self) -> np.ndarray:
        """True body rates (FRD); the onboard gyro reads these plus gyro_bias_rad_s."""
        return np.array(self._w)

    @property
    def torque_frd_nm(self) -> np.ndarray:
        """Motor torque state (body FRD), after the T1 lag."""
        return np.array(self._tau)

    @property
    def ground_force_ned_n(self) -> np.ndarray:
        """Force of the floor on the body (world NED); zero in the air."""
        return np.array(self._f_ground)

    @property
    def specific_force_frd_m_s2(self) -> np.ndarray:
        """What an ideal accelerometer would read (body FRD): R^T (a - g e3)."""
        a = self.accel_ned_m_s2
        a[2] -= GRAVITY_M_S2
        return self.r_frd_to_ned.T @ a

    # --- integration --------------------------------------------------------------------------
    def advance(self, dt_s: float) -> int:
        """Run as many fixed steps as fit into dt_s plus the remainder of earlier calls; return the count."""
        self._time_left_s += dt_s
        n = int(self._time_left_s / self.dt_s + 1e-9)
        self._time_left_s -= n * self.dt_s
        for _ in range(n):
            self.step()
        return n

    def step(self) -> None:
        """One fixed step of dt_s."""
        h = self.dt_s
        ixx, iyy, izz = self._inertia
        wx, wy, wz = self._w
        lag = self._lag_gain

        # Actuators: commanded thrust and rate-loop torque (biased gyro), each through the lag T1.
        thrust_n = self.thrust_n
        thrust_n += lag * (self._thrust_target_n - thrust_n)
        self.thrust_n = thrust_n
        tau0, tau1, tau2 = self._tau
        rate_cmd = self._rate_cmd
        if rate_cmd is None:
            tau0, tau1, tau2 = tau0 * (1.0 - lag), tau1 * (1.0 - lag), tau2 * (1.0 - lag)
        else:
            bx, by, bz = self._gyro_bias
            cx, cy, cz = rate_cmd
            t2 = self._rate_t2_s
            tau0 = tau0 + lag * (ixx * (cx - wx - bx) / t2 - tau0)
            tau1 = tau1 + lag * (iyy * (cy - wy - by) / t2 - tau1)
            tau2 = tau2 + lag * (izz * (cz - wz - bz) / t2 - tau2)
        self._tau = [tau0, tau1, tau2]

        # Rotation: Euler's equation with the gyroscopic term w x I w.
        ex, ey, ez = self._tau_ext
        wx_new = wx + h * (tau0 + ex - (wy * izz * wz - wz * iyy * wy)) / ixx
        wy_new = wy + h * (tau1 + ey - (wz * ixx * wx - wx * izz * wz)) / iyy
        wz_new = wz + h * (tau2 + ez - (wx * iyy * wy - wy * ixx * wx)) / izz

        # Attitude first, so the thrust direction and the reported acceleration share one R.
        r_new = _rotate(self._r, wx_new, wy_new, wz_new, h)

        # Translation: gravity, thrust along body -z, external force, linear drag.
        m = self._mass_kg
        drag = self._drag
        f = thrust_n
        vx, vy, vz = self._v
        fx, fy, fz = self._f_ext
        ax = (-f * r_new[2] + fx - drag * vx) / m
        ay = (-f * r_new[5] + fy - drag * vy) / m
        az = (-f * r_new[8] + fz - drag * vz) / m + GRAVITY_M_S2
        vz_new = vz + h * az
        px, py, pz = self._p
        pz_new = pz + h * vz_new

        if pz_new >= 0.0 and vz_new >= 0.0:
            # On the floor and not lifting off: it holds the body still and level.
            a0, a1, a2 = (0.0 - vx) / h, (0.0 - vy) / h, (0.0 - vz) / h
            self._a = [a0, a1, a2]
            self._f_ground = [m * (a0 - ax), m * (a1 - ay), m * (a2 - az)]
            self._p = [px, py, 0.0]
            self._v = [0.0, 0.0, 0.0]
            self._w = [0.0, 0.0, 0.0]
            if not self.on_ground:  # touchdown; while resting R is already level and stays so
                level = Rotation.from_euler("z", math.atan2(r_new[3], r_new[0])).as_matrix()
                self._r = [float(v) for v in level.ravel()]
            self.on_ground = True
        else:
            vx_new, vy_new = vx + h * ax, vy + h * ay
            self._a = [ax, ay, az]
            if self.on_ground:
                self._f_ground = [0.0, 0.0, 0.0]
            self._p = [px + h * vx_new, py + h * vy_new, pz_new]
            self._v = [vx_new, vy_new, vz_new]
            self._w = [wx_new, wy_new, wz_new]
            self._r = r_new
            self.on_ground = False

        steps = self.steps + 1
        self.steps = steps
        self.t_s = steps * h
        if steps % _REORTHONORMALISE_EVERY_STEPS == 0:
            self._r = [float(v) for v in Rotation.from_matrix(self.r_frd_to_ned).as_matrix().ravel()]
