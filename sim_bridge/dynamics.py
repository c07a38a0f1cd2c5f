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

from sim_bridge import kernel
from sim_bridge.kernel import GEAR_DECEL_M_S2, GRAVITY_M_S2  # noqa: F401  (this module's constants, compiled in there)
from sim_bridge.params import VehicleParams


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


def rotate_body(r_frd_to_ned: np.ndarray, rate_frd_rad_s: Sequence[float], dt_s: float) -> np.ndarray:
    """R exp([w dt]x): the attitude after turning at constant body rate w (FRD) for dt (eq. 2, exact)."""
    wx, wy, wz = (float(v) for v in rate_frd_rad_s)
    return np.array(kernel.rotate_f(tuple(float(v) for v in np.ravel(r_frd_to_ned)), wx, wy, wz, dt_s)).reshape(3, 3)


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


def _slice_property(start: int, size: int, doc: str = "") -> property:
    """A list view of q[start:start + size] (read and written whole, as the old list attributes were)."""

    def get(self) -> list[float]:
        return self._q[start:start + size].tolist()

    def set(self, values: Sequence[float]) -> None:
        self._q[start:start + size] = values

    return property(get, set, doc=doc)


class Quadrotor:
    """The simulated vehicle's true state and physics (world NED, body FRD, SI units).

    Input: the four ESC signals (`set_motor_commands`, PX4's motor order) and an external force and
    torque. The state is the float64 array `_q` and the constants `_qc` the compiled step
    (sim_bridge.kernel) works on; `_p`, `_v`, `_r`, ... are lists read from it (R row-major), the
    public properties numpy copies. The rotors' steady speeds are computed when the signals change.
    """

    _p = _slice_property(kernel.P, 3)
    _v = _slice_property(kernel.V, 3)
    _a = _slice_property(kernel.A, 3)
    _r = _slice_property(kernel.R, 9)
    _w = _slice_property(kernel.W, 3)
    _rotor = _slice_property(kernel.ROTOR, 4)
    _rotor_target = _slice_property(kernel.TARGET, 4)
    _tau = _slice_property(kernel.TAU, 3)
    _f_drag = _slice_property(kernel.F_DRAG, 3)
    _f_ground = _slice_property(kernel.F_GROUND, 3)
    _f_ext = _slice_property(kernel.F_EXT, 3)
    _tau_ext = _slice_property(kernel.TAU_EXT, 3)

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
        idle = float(params.rotor_idle_speed_rad_s)
        x = [float(v) for v in params.rotor_x_frd_m]
        y = [float(v) for v in params.rotor_y_frd_m]
        km = [float(d) * params.rotor_moment_ratio_m for d in params.rotor_direction]
        self._qc = np.array((
            h, 1.0 - math.exp(-h / params.motor_time_constant_up_s), 1.0 - math.exp(-h / params.motor_time_constant_down_s), ct,
            *(-ct * v for v in y), *(ct * v for v in x), *(ct * v for v in km),
            *x, *y, *(a * a + b * b for a, b in zip(x, y)),
            float(params.rotor_drag_n_per_rad_s_m_s), *(float(v) for v in params.body_drag_n_per_m2_s2),
            *(float(v) for v in params.inertia_kg_m2), float(params.mass_kg), idle, float(params.rotor_max_speed_rad_s) - idle,
        ))  # fmt: skip
        assert self._qc.shape == (kernel.QUAD_CONSTANTS,)
        self._q = q = np.zeros(kernel.QUAD_SIZE)
        q[kernel.P:kernel.P + 3] = _vec(position_ned_m)
        q[kernel.R:kernel.R + 9] = Rotation.from_euler("z", yaw_rad).as_matrix().ravel()
        q[kernel.ROTOR:kernel.ROTOR + 4] = float(rotor_speed_rad_s)
        self.on_ground = q[kernel.P + 2] >= 0.0
        if self.on_ground:
            q[kernel.P + 2] = 0.0
        self._time_left_s = 0.0

    # --- inputs -------------------------------------------------------------------------------
    def set_motor_commands(self, signals: Sequence[float] | None) -> None:
        """The four ESC signals in [0, 1] (PX4's motor order, clipped), or None: disarmed, the ESCs
        stop the motors (armed with signal 0 they spin at the idle speed)."""
        if signals is None:
            kernel.set_motors(self._q, self._qc, 0.0, 0.0, 0.0, 0.0, False)
        else:
            s0, s1, s2, s3 = signals
            kernel.set_motors(self._q, self._qc, float(s0), float(s1), float(s2), float(s3), True)

    @property
    def motor_commands(self) -> tuple[float, float, float, float] | None:
        """The ESC signals in force (None: disarmed)."""
        return self._signals

    @property
    def _signals(self) -> tuple[float, float, float, float] | None:
        q = self._q
        return tuple(q[kernel.SIGNALS:kernel.SIGNALS + 4].tolist()) if q[kernel.MOTORS_ON] else None

    def set_external(self, force_ned_n: Sequence[float], torque_frd_nm: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        """External force (world NED, N) and torque (body FRD, N m), held until changed."""
        self._f_ext = _vec(force_ned_n)
        self._tau_ext = _vec(torque_frd_nm)

    # --- state --------------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        return float(self._q[kernel.T])

    @property
    def steps(self) -> int:
        return int(self._q[kernel.STEPS])

    @property
    def on_ground(self) -> bool:
        return bool(self._q[kernel.ON_GROUND])

    @on_ground.setter
    def on_ground(self, value: bool) -> None:
        self._q[kernel.ON_GROUND] = float(bool(value))

    @property
    def rotor_angle_rad(self) -> float:
        """The rotors' mean angle, for the IMU's once-per-revolution vibration."""
        return float(self._q[kernel.ROTOR_ANGLE])

    @property
    def position_ned_m(self) -> np.ndarray:
        return self._q[kernel.P:kernel.P + 3].copy()

    @property
    def velocity_ned_m_s(self) -> np.ndarray:
        return self._q[kernel.V:kernel.V + 3].copy()

    @property
    def accel_ned_m_s2(self) -> np.ndarray:
        """True acceleration (world NED): the velocity change of the last step over dt."""
        return self._q[kernel.A:kernel.A + 3].copy()

    @property
    def r_frd_to_ned(self) -> np.ndarray:
        """Rotation matrix body FRD -> world NED (v_ned = R v_frd)."""
        return self._q[kernel.R:kernel.R + 9].reshape(3, 3).copy()

    @property
    def attitude(self) -> Rotation:
        """Rotation body FRD -> world NED."""
        return Rotation.from_matrix(self.r_frd_to_ned, assume_valid=True)

    @property
    def rate_frd_rad_s(self) -> np.ndarray:
        """True body rates (FRD); the IMU's gyro reads these with bias and noise (sim_bridge.sensors)."""
        return self._q[kernel.W:kernel.W + 3].copy()

    @property
    def rotor_speed_rad_s(self) -> np.ndarray:
        """The four rotor speeds (rad/s, PX4's motor order)."""
        return self._q[kernel.ROTOR:kernel.ROTOR + 4].copy()

    @property
    def mean_rotor_speed_rad_s(self) -> float:
        w0, w1, w2, w3 = self._rotor
        return 0.25 * (w0 + w1 + w2 + w3)

    @property
    def rotor_thrust_n(self) -> np.ndarray:
        """The four rotor thrusts (N, along body -z)."""
        return self._c_thrust * self.rotor_speed_rad_s**2

    @property
    def thrust_n(self) -> float:
        """Collective thrust (N, along body -z)."""
        return float(self.rotor_thrust_n.sum())

    @property
    def torque_frd_nm(self) -> np.ndarray:
        """The rotors' torque on the body of the last step (body FRD): thrust moments, rotor yaw
        moments and the rotor drag's yaw moment."""
        return self._q[kernel.TAU:kernel.TAU + 3].copy()

    @property
    def drag_force_ned_n(self) -> np.ndarray:
        """Rotor drag + frame drag of the last step (world NED); zero at rest."""
        return self._q[kernel.F_DRAG:kernel.F_DRAG + 3].copy()

    @property
    def ground_force_ned_n(self) -> np.ndarray:
        """Force of the floor on the body (world NED); zero in the air."""
        return self._q[kernel.F_GROUND:kernel.F_GROUND + 3].copy()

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
        kernel.quad_step(self._q, self._qc)
        if self._q[kernel.EVENTS]:
            self.finish_step()

    def finish_step(self) -> None:
        """What the compiled step leaves to scipy: levelling R at a touchdown (yaw kept), and
        re-orthonormalising it every so many steps."""
        q = self._q
        events = int(q[kernel.EVENTS])
        q[kernel.EVENTS] = 0.0
        if events & kernel.TOUCHDOWN:
            r = self._r
            q[kernel.R:kernel.R + 9] = Rotation.from_euler("z", math.atan2(r[3], r[0])).as_matrix().ravel()
        if events & kernel.REORTHONORMALISE:
            q[kernel.R:kernel.R + 9] = Rotation.from_matrix(self.r_frd_to_ned).as_matrix().ravel()
