"""Quadrotor rigid body at rotor level (after rotorpy's Multirotor and Gazebo's motor model); pure and
clock-injected, no I/O.

Frames: position and velocity in world NED (m, m/s; z > 0 would be below the floor), attitude as the
rotation matrix R from body FRD to world NED (v_ned = R v_frd), body rates and torques in FRD.
Rotors are numbered in PX4's motor order, at (x_i, y_i) in the body's x-y plane through the centre
of mass, spinning with direction d_i = +1 (CCW seen from above) or -1.

    w_ss,i = w_idle + (w_max - w_idle) s_i          ESC signal s_i in [0, 1] when armed; 0 disarmed
    w_i'   = (w_ss,i - w_i) / T                     T = spin-up or spin-down time constant
    T_i    = eta F_max (w_i / w_max)^2              thrust along body -z, so thrust vs signal is not linear
    tau    = sum_i (-y_i T_i, x_i T_i, d_i KM T_i)  + the rotor drag's yaw moment
    H_i    = -c_r w_i v_i,plane                     rotor drag, v_i = R^T v + w x r_i in the rotor plane
    D      = -c_b |v| v (per body axis)             frame drag
    m v'   = m g e3 + R ((0, 0, -sum T_i) + sum H_i + D) + f_ext
    R'     = R [w]x,      I w' = tau + tau_ext - w x I w

Rotor drag (the H-force and blade flapping) is linear in rotor speed times in-plane airspeed, as in
rotorpy (k_d) and Gazebo's motor model (rotorDragCoefficient); there is no wind (the air is at rest).
Fixed-step integration at `physics_rate_hz`: the rotor lags exactly discretised, semi-implicit Euler
for translation and body rates, the exact exponential for the attitude. The floor (z = 0) is a
contact: the body rests on it until thrust lifts it, never falls through; while resting its
horizontal velocity and body rates are zero and its attitude level (yaw kept). The floor's force
(`ground_force_ned_n`) and the drag (`drag_force_ned_n`) are reported apart from the external force.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from sim_bridge.params import VehicleParams

GRAVITY_M_S2 = 9.80665
# A touchdown's speed is taken up at most this hard (a landing gear's ~1 cm of travel at 0.7 m/s);
# within an accelerometer's range (PX4's simulated IMU: 16 g) whatever the sample rate.
GEAR_DECEL_M_S2 = 3.0 * GRAVITY_M_S2
# Rodrigues' formula keeps R orthonormal to rounding; re-orthonormalising now and then stops the
# rounding from accumulating over hours of simulated flight.
_REORTHONORMALISE_EVERY_STEPS = 1000


def thrust_coefficient_n_s2(params: VehicleParams) -> float:
    """True thrust per rotor per (rad/s)^2: efficiency x max thrust / max speed^2."""
    return params.thrust_efficiency * params.rotor_max_thrust_n / params.rotor_max_speed_rad_s**2


def hover_rotor_speed_rad_s(params: VehicleParams) -> float:
    """The rotor speed at which four equal thrusts carry the weight (the profiles' rotors are placed
    so that equal thrusts make no torque)."""
    return math.sqrt(params.mass_kg * GRAVITY_M_S2 / (4.0 * thrust_coefficient_n_s2(params)))


def hover_signal(params: VehicleParams) -> float:
    """The ESC signal (the same on all four) that truly hovers."""
    idle = params.rotor_idle_speed_rad_s
    return (hover_rotor_speed_rad_s(params) - idle) / (params.rotor_max_speed_rad_s - idle)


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

    Input: the four ESC signals (`set_motor_commands`, PX4's motor order) and an external force and
    torque. The step works on plain floats (numpy costs ~1 us per operation on 3-vectors, which
    would dominate a 1 kHz loop) with the parameters cached as floats; the properties hand out
    numpy copies. The rotors' steady speeds are computed when the signals change, not every step.
    """

    def __init__(
        self,
        params: VehicleParams,
        position_ned_m: Sequence[float] = (0.0, 0.0, 0.0),
        yaw_rad: float = 0.0,
        rotor_speed_rad_s: float = 0.0,
    ) -> None:
        self.params = params
        self.dt_s = h = 1.0 / params.physics_rate_hz
        self._c_thrust = ct = thrust_coefficient_n_s2(params)
        self._idle = float(params.rotor_idle_speed_rad_s)
        self._span = float(params.rotor_max_speed_rad_s) - self._idle
        x = [float(v) for v in params.rotor_x_frd_m]
        y = [float(v) for v in params.rotor_y_frd_m]
        km = [float(d) * params.rotor_moment_ratio_m for d in params.rotor_direction]
        # Every constant of the step in one tuple, unpacked once a step (cheaper than ~30 attribute
        # loads): the rotor lags' gains, ct and ct-weighted roll/pitch/yaw arms (torque = arm x w^2),
        # the rotor positions and |r|^2, drag coefficients, inertia, mass.
        self._constants = (
            h, 1.0 - math.exp(-h / params.motor_time_constant_up_s), 1.0 - math.exp(-h / params.motor_time_constant_down_s), ct,
            *(-ct * v for v in y), *(ct * v for v in x), *(ct * v for v in km),
            *x, *y, *(a * a + b * b for a, b in zip(x, y)),
            float(params.rotor_drag_n_per_rad_s_m_s), *(float(v) for v in params.body_drag_n_per_m2_s2),
            *(float(v) for v in params.inertia_kg_m2), float(params.mass_kg),
        )  # fmt: skip
        self.t_s = 0.0
        self.steps = 0
        self._p = _vec(position_ned_m)
        self._v = [0.0, 0.0, 0.0]
        self._a = [0.0, 0.0, 0.0]
        self._r = [float(v) for v in Rotation.from_euler("z", yaw_rad).as_matrix().ravel()]
        self._w = [0.0, 0.0, 0.0]
        self._rotor = [float(rotor_speed_rad_s)] * 4
        self.rotor_angle_rad = 0.0  # the rotors' mean angle, for the IMU's once-per-revolution vibration
        self._rotor_target = [0.0, 0.0, 0.0, 0.0]
        self._signals: tuple[float, float, float, float] | None = None
        self._tau = [0.0, 0.0, 0.0]
        self._f_drag = [0.0, 0.0, 0.0]
        self._f_ground = [0.0, 0.0, 0.0]
        self.on_ground = self._p[2] >= 0.0
        if self.on_ground:
            self._p[2] = 0.0
        self._f_ext = [0.0, 0.0, 0.0]
        self._tau_ext = [0.0, 0.0, 0.0]
        self._time_left_s = 0.0

    # --- inputs -------------------------------------------------------------------------------
    def set_motor_commands(self, signals: Sequence[float] | None) -> None:
        """The four ESC signals in [0, 1] (PX4's motor order, clipped), or None: disarmed, the ESCs
        stop the motors (armed with signal 0 they spin at the idle speed)."""
        if signals is None:
            self._signals = None
            self._rotor_target = [0.0, 0.0, 0.0, 0.0]
            return
        s0, s1, s2, s3 = signals
        s0 = 0.0 if s0 < 0.0 else (1.0 if s0 > 1.0 else s0)
        s1 = 0.0 if s1 < 0.0 else (1.0 if s1 > 1.0 else s1)
        s2 = 0.0 if s2 < 0.0 else (1.0 if s2 > 1.0 else s2)
        s3 = 0.0 if s3 < 0.0 else (1.0 if s3 > 1.0 else s3)
        self._signals = (s0, s1, s2, s3)
        idle, span = self._idle, self._span
        self._rotor_target = [idle + span * s0, idle + span * s1, idle + span * s2, idle + span * s3]

    @property
    def motor_commands(self) -> tuple[float, float, float, float] | None:
        """The ESC signals in force (None: disarmed)."""
        return self._signals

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
        """True body rates (FRD); the IMU's gyro reads these with bias and noise (sim_bridge.sensors)."""
        return np.array(self._w)

    @property
    def rotor_speed_rad_s(self) -> np.ndarray:
        """The four rotor speeds (rad/s, PX4's motor order)."""
        return np.array(self._rotor)

    @property
    def mean_rotor_speed_rad_s(self) -> float:
        w0, w1, w2, w3 = self._rotor
        return 0.25 * (w0 + w1 + w2 + w3)

    @property
    def rotor_thrust_n(self) -> np.ndarray:
        """The four rotor thrusts (N, along body -z)."""
        return self._c_thrust * np.array(self._rotor) ** 2

    @property
    def thrust_n(self) -> float:
        """Collective thrust (N, along body -z)."""
        return float(self.rotor_thrust_n.sum())

    @property
    def torque_frd_nm(self) -> np.ndarray:
        """The rotors' torque on the body of the last step (body FRD): thrust moments, rotor yaw
        moments and the rotor drag's yaw moment."""
        return np.array(self._tau)

    @property
    def drag_force_ned_n(self) -> np.ndarray:
        """Rotor drag + frame drag of the last step (world NED); zero at rest."""
        return np.array(self._f_drag)

    @property
    def ground_force_ned_n(self) -> np.ndarray:
        """Force of the floor on the body (world NED); zero in the air."""
        return np.array(self._f_ground)

    @property
    def specific_force_frd_m_s2(self) -> np.ndarray:
        """What an ideal accelerometer reads (body FRD): R^T (a - g e3)."""
        return np.array(self.specific_force_floats())

    def specific_force_floats(self) -> tuple[float, float, float]:
        """`specific_force_frd_m_s2` as three floats (for the IMU, without numpy)."""
        ax, ay, az = self._a
        az -= GRAVITY_M_S2
        r = self._r
        return (
            r[0] * ax + r[3] * ay + r[6] * az,
            r[1] * ax + r[4] * ay + r[7] * az,
            r[2] * ax + r[5] * ay + r[8] * az,
        )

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
        (h, up, down, c, roll0, roll1, roll2, roll3, pitch0, pitch1, pitch2, pitch3, yaw0, yaw1, yaw2, yaw3,
         x0, x1, x2, x3, y0, y1, y2, y3, rr0, rr1, rr2, rr3, crd, cdx, cdy, cdz, ixx, iyy, izz, m) = self._constants  # fmt: skip
        wx, wy, wz = self._w

        # Rotors: each speed lags its ESC's steady speed, faster spinning up than down.
        w0, w1, w2, w3 = self._rotor
        t0, t1, t2, t3 = self._rotor_target
        w0 += (up if t0 > w0 else down) * (t0 - w0)
        w1 += (up if t1 > w1 else down) * (t1 - w1)
        w2 += (up if t2 > w2 else down) * (t2 - w2)
        w3 += (up if t3 > w3 else down) * (t3 - w3)
        self._rotor = [w0, w1, w2, w3]
        q0, q1, q2, q3 = w0 * w0, w1 * w1, w2 * w2, w3 * w3
        thrust_n = c * (q0 + q1 + q2 + q3)
        tau0 = roll0 * q0 + roll1 * q1 + roll2 * q2 + roll3 * q3
        tau1 = pitch0 * q0 + pitch1 * q1 + pitch2 * q2 + pitch3 * q3
        tau2 = yaw0 * q0 + yaw1 * q1 + yaw2 * q2 + yaw3 * q3

        # Aerodynamics in the body frame (air at rest): rotor drag in each rotor's plane, where the
        # yaw rate adds w x r to the body's airspeed, and frame drag.
        r = self._r
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
        vx, vy, vz = self._v
        bx = r00 * vx + r10 * vy + r20 * vz
        by = r01 * vx + r11 * vy + r21 * vz
        bz = r02 * vx + r12 * vy + r22 * vz
        sum_w = w0 + w1 + w2 + w3
        self.rotor_angle_rad += 0.25 * sum_w * h
        sum_wx = w0 * x0 + w1 * x1 + w2 * x2 + w3 * x3
        sum_wy = w0 * y0 + w1 * y1 + w2 * y2 + w3 * y3
        hx = -crd * (sum_w * bx - wz * sum_wy)
        hy = -crd * (sum_w * by + wz * sum_wx)
        tau2 -= crd * (by * sum_wx - bx * sum_wy + wz * (w0 * rr0 + w1 * rr1 + w2 * rr2 + w3 * rr3))
        self._tau = [tau0, tau1, tau2]
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        fbx = hx - cdx * speed * bx
        fby = hy - cdy * speed * by
        fbz = -cdz * speed * bz
        dx = r00 * fbx + r01 * fby + r02 * fbz
        dy = r10 * fbx + r11 * fby + r12 * fbz
        dz = r20 * fbx + r21 * fby + r22 * fbz
        self._f_drag = [dx, dy, dz]

        # Rotation: Euler's equation with the gyroscopic term w x I w.
        ex, ey, ez = self._tau_ext
        wx_new = wx + h * (tau0 + ex - (wy * izz * wz - wz * iyy * wy)) / ixx
        wy_new = wy + h * (tau1 + ey - (wz * ixx * wx - wx * izz * wz)) / iyy
        wz_new = wz + h * (tau2 + ez - (wx * iyy * wy - wy * ixx * wx)) / izz

        # Attitude first, so the thrust direction and the reported acceleration share one R.
        r_new = _rotate(r, wx_new, wy_new, wz_new, h)

        # Translation: gravity, thrust along body -z, drag, external force.
        f = thrust_n
        fx, fy, fz = self._f_ext
        ax = (-f * r_new[2] + fx + dx) / m
        ay = (-f * r_new[5] + fy + dy) / m
        az = (-f * r_new[8] + fz + dz) / m + GRAVITY_M_S2
        vz_new = vz + h * az
        px, py, pz = self._p
        pz_new = pz + h * vz_new

        if pz_new >= 0.0 and vz_new >= 0.0:
            # On the floor and not lifting off: it holds the body at z = 0, level and not turning; the
            # landing gear and friction take up what is left of a touchdown's speed at up to
            # GEAR_DECEL_M_S2 (stopping it within one step would read as a 100 g spike in the IMU).
            speed = math.sqrt(vx * vx + vy * vy + vz * vz)
            brake = GEAR_DECEL_M_S2 * h
            k = (speed - brake) / speed if speed > brake else 0.0
            v0, v1, v2 = vx * k, vy * k, vz * k
            a0, a1, a2 = (v0 - vx) / h, (v1 - vy) / h, (v2 - vz) / h
            self._a = [a0, a1, a2]
            self._f_ground = [m * (a0 - ax), m * (a1 - ay), m * (a2 - az)]
            self._p = [px + h * v0, py + h * v1, 0.0]
            self._v = [v0, v1, v2]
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
