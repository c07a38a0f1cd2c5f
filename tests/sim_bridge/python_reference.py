"""The simulator's physics step as it was in plain-float Python, before sim_bridge.kernel compiled
it: the reference that tests/sim_bridge/test_sim_kernel.py flies beside the compiled path. Used by
nothing else; not to be edited except to follow a deliberate change of the physics or firmware.

Verbatim copies of Quadrotor (dynamics.py), AngularVelocityFilter and RateController
(rate_control.py), ControlAllocator's allocate (allocation.py), NormalStream, Triad and Imu
(sensors.py), FlightController and Multicopter (flight_controller.py) and Simulation and
HilSimulation (simulation.py); what did not move into the kernel (parameters, the mix, the
autopilot, mocap, scenario, magnetometer and barometer) is imported from sim_bridge.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from sim_bridge.allocation import effectiveness_matrix, normalized_mix
from sim_bridge.autopilot import AUTOPILOT_RATE_HZ, Autopilot
from sim_bridge.dynamics import quat_wxyz_from_matrix
from sim_bridge.flight_controller import FIRMWARE_PARAMS
from sim_bridge.mocap import MocapFrame, MocapModel
from sim_bridge.params import ImuParams, SimConfig, SimConfigError, VehicleParams
from sim_bridge.rate_control import _alpha, _biquad_lowpass
from sim_bridge.scenario import Scenario, ScenarioClock
from sim_bridge.sensors import Barometer, Magnetometer

GRAVITY_M_S2 = 9.80665
GEAR_DECEL_M_S2 = 3.0 * GRAVITY_M_S2
_REORTHONORMALISE_EVERY_STEPS = 1000
I_FACTOR_RATE_RAD_S = math.radians(400.0)
AXES = ("ROLL", "PITCH", "YAW")
INT_LIMITS = ("MC_RR_INT_LIM", "MC_PR_INT_LIM", "MC_YR_INT_LIM")
MINIMUM_YAW_MARGIN = 0.15
WEAK_EFFECTIVENESS = 0.2
FLT_EPSILON = 1.1920929e-07
_NONE_SATURATED = (False, False, False)
NOISE_BLOCK = 3 * 512
TRUTH_PERIOD_S = 0.01
IMU_INTEGRATION_S = 1.0 / 200.0
_MOTORS_OFF = (0.0, 0.0, 0.0, 0.0)
TruthSink = Callable[[tuple[float, ...]], None]
MocapSink = Callable[[MocapFrame], None]


def thrust_coefficient_n_s2(params: VehicleParams) -> float:
    return params.thrust_efficiency * params.rotor_max_thrust_n / params.rotor_max_speed_rad_s**2


def thrust_model_signal(rel_thrust: float, factor: float) -> float:
    """The motor signal s with factor s^2 + (1 - factor) s = rel_thrust (PX4's THR_MDL_FAC inverse)."""
    if not (FLT_EPSILON < factor <= 1.0) or -FLT_EPSILON <= rel_thrust <= FLT_EPSILON:
        return rel_thrust
    b = 1.0 - factor
    half_b_over_a = b / (2.0 * factor)
    if rel_thrust > 0.0:
        return -half_b_over_a + math.sqrt(half_b_over_a * half_b_over_a + rel_thrust / factor)
    return half_b_over_a - math.sqrt(half_b_over_a * half_b_over_a - rel_thrust / factor)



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



def _vec(values: Sequence[float]) -> list[float]:
    return [float(values[0]), float(values[1]), float(values[2])]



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


class AngularVelocityFilter:
    """The rate and angular acceleration the rate controller reads, from raw gyro samples (FRD)."""

    def __init__(self, sample_rate_hz: float, gyro_cutoff_hz: float, dgyro_cutoff_hz: float) -> None:
        self._b0, self._b1, self._b2, self._a1, self._a2 = _biquad_lowpass(sample_rate_hz, gyro_cutoff_hz)
        self._alpha = _alpha(sample_rate_hz, dgyro_cutoff_hz)
        self._d1: list[float] | None = None  # the biquads' delay elements; None until the first sample
        self._d2 = [0.0, 0.0, 0.0]
        self._last = [0.0, 0.0, 0.0]
        self._accel = [0.0, 0.0, 0.0]

    def update(
        self, gyro_frd_rad_s: tuple[float, float, float], dt_s: float
    ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(filtered rate rad/s, filtered angular acceleration rad/s^2), body FRD, after one sample."""
        b0, b1, b2, a1, a2 = self._b0, self._b1, self._b2, self._a1, self._a2
        g0, g1, g2 = gyro_frd_rad_s
        if self._d1 is None:  # PX4 resets the filters to the first sample (their steady state)
            k = 1.0 / (1.0 + a1 + a2)
            self._d1 = [g0 * k, g1 * k, g2 * k]
            self._d2 = list(self._d1)
            self._last = [g0, g1, g2]
        (p0, p1, p2), (q0, q1, q2) = self._d1, self._d2  # delay elements -1 and -2
        n0 = g0 - p0 * a1 - q0 * a2
        n1 = g1 - p1 * a1 - q1 * a2
        n2 = g2 - p2 * a1 - q2 * a2
        y0 = n0 * b0 + p0 * b1 + q0 * b2
        y1 = n1 * b0 + p1 * b1 + q1 * b2
        y2 = n2 * b0 + p2 * b1 + q2 * b2
        self._d2, self._d1 = self._d1, [n0, n1, n2]
        l0, l1, l2 = self._last
        self._last = [y0, y1, y2]
        c0, c1, c2 = self._accel
        inv_dt, alpha = 1.0 / dt_s, self._alpha
        c0 += alpha * ((y0 - l0) * inv_dt - c0)
        c1 += alpha * ((y1 - l1) * inv_dt - c1)
        c2 += alpha * ((y2 - l2) * inv_dt - c2)
        self._accel = [c0, c1, c2]
        return (y0, y1, y2), (c0, c1, c2)


class RateController:
    """PX4's multicopter rate PID on the filtered gyro; gains from the PX4 parameters (MC_*)."""

    def __init__(self, px4: Mapping[str, float]) -> None:
        k = [float(px4[f"MC_{a}RATE_K"]) for a in AXES]
        self._p = tuple(k[i] * px4[f"MC_{a}RATE_P"] for i, a in enumerate(AXES))
        self._i = tuple(k[i] * px4[f"MC_{a}RATE_I"] for i, a in enumerate(AXES))
        self._d = tuple(k[i] * px4[f"MC_{a}RATE_D"] for i, a in enumerate(AXES))
        self._ff = tuple(float(px4[f"MC_{a}RATE_FF"]) for a in AXES)
        self._int_limit = tuple(float(px4[name]) for name in INT_LIMITS)
        cutoff_hz = float(px4["MC_YAW_TQ_CUTOFF"])
        self._yaw_tau_s = 1.0 / (2.0 * math.pi * cutoff_hz) if cutoff_hz > 1.2e-7 else 0.0
        self.integral = [0.0, 0.0, 0.0]
        self._yaw_torque = 0.0
        # Saturation seen by the control allocator, per axis: True where more torque of that sign
        # could not be had, so the integrator must not push further (PX4's anti-windup).
        self.saturated_positive = (False, False, False)
        self.saturated_negative = (False, False, False)

    def reset_integral(self) -> None:
        self.integral = [0.0, 0.0, 0.0]

    def carry_state_from(self, other: RateController) -> None:
        """Continue where `other` (the same loop before a parameter change) was."""
        self.integral = list(other.integral)
        self._yaw_torque = other._yaw_torque
        self.saturated_positive, self.saturated_negative = other.saturated_positive, other.saturated_negative

    def update(
        self,
        rate_frd_rad_s: tuple[float, float, float],
        angular_accel_frd_rad_s2: tuple[float, float, float],
        rate_sp_frd_rad_s: tuple[float, float, float],
        dt_s: float,
        landed: bool,
    ) -> tuple[float, float, float]:
        """Normalized torque setpoint (body FRD) for one gyro sample; integrates unless landed."""
        dt_s = min(max(dt_s, 0.000125), 0.02)  # MulticopterRateControl's guard
        r0, r1, r2 = rate_frd_rad_s
        a0, a1, a2 = angular_accel_frd_rad_s2
        s0, s1, s2 = rate_sp_frd_rad_s
        e0, e1, e2 = s0 - r0, s1 - r1, s2 - r2
        p0, p1, p2 = self._p
        d0, d1, d2 = self._d
        f0, f1, f2 = self._ff
        i0, i1, i2 = self.integral
        torque0 = p0 * e0 + i0 - d0 * a0 + f0 * s0
        torque1 = p1 * e1 + i1 - d1 * a1 + f1 * s1
        torque2 = p2 * e2 + i2 - d2 * a2 + f2 * s2
        if not landed:
            k0, k1, k2 = self._i
            m0, m1, m2 = self._int_limit
            up, down = self.saturated_positive, self.saturated_negative
            self.integral = [
                _integrate(i0, e0, k0, m0, dt_s, up[0], down[0]),
                _integrate(i1, e1, k1, m1, dt_s, up[1], down[1]),
                _integrate(i2, e2, k2, m2, dt_s, up[2], down[2]),
            ]
        # The yaw torque low-pass (rotor acceleration makes high-frequency yaw torque).
        yaw = self._yaw_torque
        yaw += dt_s / (self._yaw_tau_s + dt_s) * (torque2 - yaw)
        self._yaw_torque = yaw
        return torque0, torque1, yaw


def _integrate(
    value: float, error: float, gain: float, limit: float, dt_s: float, saturated_up: bool, saturated_down: bool
) -> float:
    """One axis of RateControl::updateIntegral: the new integrator state."""
    if saturated_up and error > 0.0:
        error = 0.0
    if saturated_down and error < 0.0:
        error = 0.0
    fade = error / I_FACTOR_RATE_RAD_S
    fade = 1.0 - fade * fade
    if fade < 0.0:
        fade = 0.0
    new = value + fade * gain * error * dt_s
    if not math.isfinite(new):  # PX4 keeps the old value then
        return value
    return -limit if new < -limit else (limit if new > limit else new)


class ControlAllocator:
    """Normalized torque (body FRD) and collective thrust (0..1) -> four rotor thrusts (0..1).

    Raises ValueError for a geometry that cannot make roll, pitch and yaw torque independently.
    """

    def __init__(
        self, rotor_x_m: Sequence[float], rotor_y_m: Sequence[float], rotor_km: Sequence[float], normalize_rpy: bool = True
    ) -> None:
        b = effectiveness_matrix(rotor_x_m, rotor_y_m, rotor_km)
        # Nearly dependent rows (e.g. KMs equal to float32 rounding) would make a huge mix.
        singular = np.linalg.svd(b[[0, 1, 2, 5]], compute_uv=False)
        if singular[-1] < 1e-3 * singular[0]:
            raise ValueError("the rotors cannot make roll, pitch and yaw torque and thrust independently")
        mix, scale = normalized_mix(b, normalize_rpy)
        self._roll = tuple(float(v) for v in mix[:, 0])
        self._pitch = tuple(float(v) for v in mix[:, 1])
        self._yaw = tuple(float(v) for v in mix[:, 2])
        self._thrust_z = tuple(float(v) for v in mix[:, 5])  # PX4's thrust z is -thrust: these are < 0
        self._effectiveness = b
        self._scale = scale
        self.saturated_positive = self.saturated_negative = _NONE_SATURATED

    def allocate(self, roll: float, pitch: float, yaw: float, thrust: float) -> list[float]:
        """The four rotors' normalized thrust in [0, 1]; sets the saturation flags per torque axis."""
        tz = -thrust
        r0, r1, r2, r3 = self._roll
        p0, p1, p2, p3 = self._pitch
        y0, y1, y2, y3 = self._yaw
        t0, t1, t2, t3 = self._thrust_z
        u0 = r0 * roll + p0 * pitch + t0 * tz
        u1 = r1 * roll + p1 * pitch + t1 * tz
        u2 = r2 * roll + p2 * pitch + t2 * tz
        u3 = r3 * roll + p3 * pitch + t3 * tz
        v0, v1, v2, v3 = u0 + y0 * yaw, u1 + y1 * yaw, u2 + y2 * yaw, u3 + y3 * yaw
        if (0.0 <= u0 <= 1.0 and 0.0 <= u1 <= 1.0 and 0.0 <= u2 <= 1.0 and 0.0 <= u3 <= 1.0
                and 0.0 <= v0 <= 1.0 and 0.0 <= v1 <= 1.0 and 0.0 <= v2 <= 1.0 and 0.0 <= v3 <= 1.0):  # fmt: skip
            # Nothing saturates: every desaturation gain below would be zero.
            self.saturated_positive = self.saturated_negative = _NONE_SATURATED
            return [v0, v1, v2, v3]
        act = [u0, u1, u2, u3]
        mr, mp, my, mt = self._roll, self._pitch, self._yaw, self._thrust_z
        _desaturate(act, mt, 1.0, increase_only=True)
        _desaturate(act, mr, 1.0)
        _desaturate(act, mp, 1.0)
        for i in range(4):
            act[i] += my[i] * yaw
        _desaturate(act, my, 1.0 + MINIMUM_YAW_MARGIN)
        _desaturate(act, mt, 1.0, increase_only=True)
        act = [min(max(u, 0.0), 1.0) for u in act]
        self._saturation((roll, pitch, yaw, 0.0, 0.0, tz), act)
        return act

    def _saturation(self, control: tuple[float, ...], act: list[float]) -> None:
        """What the rotors could not give, per torque axis (ControlAllocator's status)."""
        allocated = (self._effectiveness @ np.array(act)) * self._scale
        missing = [control[i] - float(allocated[i]) for i in range(3)]
        if missing[0] ** 2 + missing[1] ** 2 + missing[2] ** 2 < 1e-6:  # torque_setpoint_achieved
            self.saturated_positive = self.saturated_negative = _NONE_SATURATED
            return
        self.saturated_positive = tuple(m > FLT_EPSILON for m in missing)
        self.saturated_negative = tuple(m < -FLT_EPSILON for m in missing)


def _desaturate(act: list[float], direction: Sequence[float], act_max: float, increase_only: bool = False) -> None:
    """Move `act` along `direction` to bring it inside [0, act_max], twice (the second time half)."""
    gain = _desaturation_gain(act, direction, act_max)
    if increase_only and gain < 0.0:
        return
    for i in range(4):
        act[i] += gain * direction[i]
    gain = 0.5 * _desaturation_gain(act, direction, act_max)
    for i in range(4):
        act[i] += gain * direction[i]


def _desaturation_gain(act: list[float], direction: Sequence[float], act_max: float) -> float:
    k_min = k_max = 0.0
    for i in range(4):
        d = direction[i]
        if abs(d) < WEAK_EFFECTIVENESS:
            continue
        u = act[i]
        if u < 0.0:
            k = -u / d
            k_min, k_max = min(k_min, k), max(k_max, k)
        if u > act_max:
            k = (act_max - u) / d
            k_min, k_max = min(k_min, k), max(k_max, k)
    return k_min + k_max


class NormalStream:
    """Standard normal numbers from one seeded generator, drawn a block at a time.

    Each sensor has its own stream (seed, key), so how often one is read never changes another's
    noise: the gyro the rate controller flies on is the same whatever the telemetry streams.
    """

    def __init__(self, seed: int, key: int) -> None:
        self._rng = np.random.default_rng([seed, key])
        self._block: list[float] = []
        self._index = 0

    def three(self) -> tuple[float, float, float]:
        i = self._index
        if i + 3 > len(self._block):
            self._block = self._rng.standard_normal(NOISE_BLOCK).tolist()
            i = 0
        self._index = i + 3
        z = self._block
        return z[i], z[i + 1], z[i + 2]


class Triad:
    """A 3-axis sensor: reading = truth + bias + white noise (density per sqrt(Hz)) + disturbance."""

    def __init__(self, bias: Sequence[float], noise_density_per_sqrt_hz: float, normals: NormalStream) -> None:
        self.bias = (float(bias[0]), float(bias[1]), float(bias[2]))
        self.noise_density = float(noise_density_per_sqrt_hz)
        self._normals = normals

    def measure(
        self, x: float, y: float, z: float, dt_s: float, disturbance: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ) -> tuple[float, float, float]:
        """One reading of the true (x, y, z), averaged over dt_s seconds."""
        sigma = self.noise_density / math.sqrt(dt_s)
        n0, n1, n2 = self._normals.three()
        bx, by, bz = self.bias
        d0, d1, d2 = disturbance
        return x + bx + sigma * n0 + d0, y + by + sigma * n1 + d1, z + bz + sigma * n2 + d2


class Imu:
    """Gyro (rad/s) and accelerometer (m/s^2), body FRD, on an airframe with rotors up to max_rotor_speed.

    Vibration: the rotors' imbalance shakes the IMU once per revolution (x with sin, y with cos of
    the rotors' mean angle, z at twice the rate: the blade pass of two-bladed props), with the
    configured amplitudes at full speed scaled by (speed / max speed)^2, as an imbalance force is.
    A sample is the average over its interval, the vibration's too (PX4's VehicleIMU integrates the
    sensor over IMU_INTEG_RATE's 5 ms before HIGHRES_IMU carries it): what is left of a tone faster
    than the interval is aliased, as a real IMU's is.
    The rotor angle and mean speed come from the rigid body (Quadrotor.rotor_angle_rad).
    """

    def __init__(self, params: ImuParams, max_rotor_speed_rad_s: float) -> None:
        self.params = params
        self.gyro = Triad(params.gyro_bias_rad_s, params.gyro_noise_rad_s_per_sqrt_hz, NormalStream(params.seed, 0))
        self.accel = Triad(params.accel_bias_m_s2, params.accel_noise_m_s2_per_sqrt_hz, NormalStream(params.seed, 1))
        self._inv_max_speed2 = 1.0 / max_rotor_speed_rad_s**2

    def _shake(self, amplitude: Sequence[float], rotor_angle_rad: float, rotor_speed_rad_s: float,
               dt_s: float) -> tuple[float, float, float]:
        """The vibration averaged over the sample's interval dt_s, the rotors having turned at their
        speed through it: a once-per-revolution tone averaged over a window of angle φ = ω·dt is
        sinc(φ/2) of its amplitude at the window's middle angle. PX4's HIGHRES_IMU carries the
        accelerometer integrated over IMU_INTEG_RATE's period (VehicleIMU); its rate loop's gyro is
        low-pass filtered, of which the average over the loop's period is the simplest form."""
        level = rotor_speed_rad_s * rotor_speed_rad_s * self._inv_max_speed2
        half = 0.5 * rotor_speed_rad_s * dt_s  # half the angle turned through the interval
        middle = rotor_angle_rad - half
        once = level * _sinc(half)  # the once-per-revolution tone's share; z's blade pass turns twice as far
        return (
            amplitude[0] * once * math.sin(middle),
            amplitude[1] * once * math.cos(middle),
            amplitude[2] * level * _sinc(2.0 * half) * math.sin(2.0 * middle),
        )

    def read_gyro(
        self, rate_frd_rad_s: Sequence[float], rotor_angle_rad: float, rotor_speed_rad_s: float, dt_s: float
    ) -> tuple[float, float, float]:
        """The gyro's body rates (FRD, rad/s), averaged over dt_s, with the rotors at their mean
        angle and speed (rad, rad/s)."""
        shake = self._shake(self.params.gyro_vibration_rad_s, rotor_angle_rad, rotor_speed_rad_s, dt_s)
        return self.gyro.measure(rate_frd_rad_s[0], rate_frd_rad_s[1], rate_frd_rad_s[2], dt_s, shake)

    def read_accel(
        self, specific_force_frd_m_s2: Sequence[float], rotor_angle_rad: float, rotor_speed_rad_s: float, dt_s: float
    ) -> tuple[float, float, float]:
        """The accelerometer's specific force (FRD, m/s^2; -g along z at rest), averaged over dt_s."""
        shake = self._shake(self.params.accel_vibration_m_s2, rotor_angle_rad, rotor_speed_rad_s, dt_s)
        f = specific_force_frd_m_s2
        return self.accel.measure(f[0], f[1], f[2], dt_s, shake)


def _sinc(x: float) -> float:
    return math.sin(x) / x if abs(x) > 1e-6 else 1.0


class FlightController:
    """PX4's rate loop, control allocation and thrust model, from the PX4 parameters `px4`.

    Raises SimConfigError for parameters it cannot fly with (a rotor geometry without authority).
    """

    def __init__(
        self, px4: Mapping[str, float], previous: FlightController | None = None, max_rate_hz: float = math.inf
    ) -> None:
        # The gyro cannot be read faster than the rigid body steps (max_rate_hz): its filters are
        # designed for the rate it is really read at.
        self.rate_hz = min(float(px4["IMU_GYRO_RATEMAX"]), max_rate_hz)
        self._filter_params = (self.rate_hz, float(px4["IMU_GYRO_CUTOFF"]), float(px4["IMU_DGYRO_CUTOFF"]))
        self.gyro_filter = AngularVelocityFilter(*self._filter_params)
        self.rate_control = RateController(px4)
        if previous is not None:
            # A parameter changed in flight: PX4 updates gains, it does not restart the loop.
            self.rate_control.carry_state_from(previous.rate_control)
            if previous._filter_params == self._filter_params:
                self.gyro_filter = previous.gyro_filter
        try:
            self.allocator = ControlAllocator(
                [px4[f"CA_ROTOR{i}_PX"] for i in range(4)],
                [px4[f"CA_ROTOR{i}_PY"] for i in range(4)],
                [px4[f"CA_ROTOR{i}_KM"] for i in range(4)],
            )
        except ValueError as e:
            raise SimConfigError(f"[px4] CA_ROTOR*: {e}") from None
        self.thrust_model_factor = float(px4["THR_MDL_FAC"])

    def update(
        self,
        gyro_frd_rad_s: tuple[float, float, float],
        dt_s: float,
        thrust_norm: float,
        rate_sp_frd_rad_s: Sequence[float] | None,
        landed: bool,
    ) -> list[float] | None:
        """One gyro sample (raw, FRD rad/s, dt_s after the last) -> the four ESC signals in PX4's
        motor order; None when the rate setpoint is None (disarmed: PX4 stops the motors and resets
        the integrator)."""
        rates, accel = self.gyro_filter.update(gyro_frd_rad_s, dt_s)
        rc = self.rate_control
        if rate_sp_frd_rad_s is None:
            rc.reset_integral()
            return None
        alloc = self.allocator
        rc.saturated_positive, rc.saturated_negative = alloc.saturated_positive, alloc.saturated_negative
        sp = (rate_sp_frd_rad_s[0], rate_sp_frd_rad_s[1], rate_sp_frd_rad_s[2])
        roll, pitch, yaw = rc.update(rates, accel, sp, dt_s, landed)
        thrusts = alloc.allocate(roll, pitch, yaw, thrust_norm)
        k = self.thrust_model_factor
        return thrusts if k == 0.0 else [thrust_model_signal(u, k) for u in thrusts]


class Multicopter:
    """An airframe flown by its firmware: rigid body + IMU + FlightController at the gyro rate.

    `set_setpoint(thrust_norm, rate_sp_frd_rad_s, landed)` is what PX4's rate loop gets (rates
    None: disarmed); `step()` advances one physics step. `quad`, `imu` and `controller` are the parts.
    """

    def __init__(self, config: SimConfig, px4: Mapping[str, float] | None = None, **quad_kwargs) -> None:
        self.quad = Quadrotor(config.vehicle, **quad_kwargs)
        self.imu = Imu(config.imu, config.vehicle.rotor_max_speed_rad_s)
        self.thrust_norm = 0.0
        self.rate_sp_frd_rad_s: tuple[float, float, float] | None = None
        self.landed = True
        self.gyro_frd_rad_s = (0.0, 0.0, 0.0)  # the last raw sample the rate loop read
        self.controller: FlightController | None = None
        self.configure(dataclasses.asdict(config.px4) if px4 is None else px4)

    def configure(self, px4: Mapping[str, float]) -> None:
        """(Re)build the firmware from PX4 parameters; SimConfigError (and nothing changed) if it
        cannot fly with them. In flight the integrator and, unless their parameters changed, the
        gyro filters carry over."""
        previous = self.controller
        controller = FlightController(px4, previous, max_rate_hz=self.quad.params.physics_rate_hz)
        self.controller = controller
        if previous is None or previous.rate_hz != controller.rate_hz:
            self._period_s = 1.0 / controller.rate_hz
            self._index = math.ceil(self.quad.t_s * controller.rate_hz - 1e-9)  # from now on: no step uncommanded
            self._next_sample_s = self._index * self._period_s
            self._last_sample_s: float | None = None

    def set_setpoint(self, thrust_norm: float, rate_sp_frd_rad_s: Sequence[float] | None, landed: bool = False) -> None:
        """Collective thrust 0..1 and body rates (FRD, rad/s; None: disarmed); `landed` freezes the
        rate integrator (PX4: landed or maybe landed)."""
        self.thrust_norm = min(max(float(thrust_norm), 0.0), 1.0)
        self.rate_sp_frd_rad_s = None if rate_sp_frd_rad_s is None else tuple(float(v) for v in rate_sp_frd_rad_s)
        self.landed = landed

    def step(self) -> None:
        quad = self.quad
        t_s = quad.t_s
        if t_s + 1e-9 >= self._next_sample_s:
            last_s = self._last_sample_s
            dt_s = self._period_s if last_s is None else t_s - last_s
            self._last_sample_s = t_s
            self._index += 1
            self._next_sample_s = self._index * self._period_s
            w0, w1, w2, w3 = quad._rotor
            mean_speed = 0.25 * (w0 + w1 + w2 + w3)
            gyro = self.imu.read_gyro(quad._w, quad.rotor_angle_rad, mean_speed, dt_s)
            self.gyro_frd_rad_s = gyro
            signals = self.controller.update(gyro, dt_s, self.thrust_norm, self.rate_sp_frd_rad_s, self.landed)
            quad.set_motor_commands(signals)
        quad.step()

    def advance(self, dt_s: float) -> int:
        """Run the whole physics steps that fit into dt_s (see Quadrotor.advance); return the count."""
        quad = self.quad
        n = int((dt_s + quad._time_left_s) / quad.dt_s + 1e-9)
        quad._time_left_s += dt_s - n * quad.dt_s
        for _ in range(n):
            self.step()
        return n


class _StateView:
    """The autopilot's estimate (EstimatedState's fields) read from the rigid body when asked."""

    __slots__ = ("_quad",)

    def __init__(self, quad: Quadrotor) -> None:
        self._quad = quad

    @property
    def position_ned_m(self) -> np.ndarray:
        return np.array(self._quad._p)

    @property
    def velocity_ned_m_s(self) -> np.ndarray:
        return np.array(self._quad._v)

    @property
    def r_frd_to_ned(self) -> np.ndarray:
        return np.array(self._quad._r).reshape(3, 3)

    @property
    def on_ground(self) -> bool:
        return self._quad.on_ground

    @property
    def accel_down_m_s2(self) -> float:
        return self._quad._a[2]

    @property
    def thrust_axis_down(self) -> float:
        return self._quad._r[8]


class _World:
    """What both ways of flying share: the rigid body and IMU, the scenario and hand, mocap, truth.

    `spawn_ned_m`: where the vehicle starts (on the floor: z is clamped to 0 by the floor).
    `scenario_delay_s`: the scenario runs this much later than its time reference (a fleet's stagger).
    """

    def __init__(
        self,
        config: SimConfig,
        quad: Quadrotor,
        imu: Imu,
        scenario: Scenario | None,
        truth_sink: TruthSink | None,
        mocap_sink: MocapSink | None,
        spawn_ned_m: Sequence[float],
        scenario_delay_s: float,
    ) -> None:
        self.config = config
        self.quad = quad
        self.imu = imu
        self.spawn_ned_m = (float(spawn_ned_m[0]), float(spawn_ned_m[1]), float(spawn_ned_m[2]))
        self.mocap = MocapModel(config.mocap)
        self.scenario = scenario
        self.scenario_clock = ScenarioClock(scenario.time_reference if scenario else "takeoff")
        self.scenario_delay_s = float(scenario_delay_s)
        self.truth_sink = truth_sink
        self.mocap_sink = mocap_sink
        self._manual = (0.0, 0.0, 0.0)
        self._force = (0.0, 0.0, 0.0)  # scenario + manual, world NED: what the last step applied
        self._torque = (0.0, 0.0, 0.0)
        # (start, end, ramp, fx, fy, fz, tx, ty, tz) of each push, for Scenario.force_at's arithmetic on floats
        self._pushes = tuple((p.start_s, p.end_s, p.ramp_s, *p.force_n, *p.torque_nm) for p in scenario.pushes) if scenario else ()
        self._pushes_from_s = min((p[0] for p in self._pushes), default=0.0)  # no push outside this window
        self._pushes_to_s = max((p[1] for p in self._pushes), default=0.0)
        self._next_truth_s = TRUTH_PERIOD_S

    @property
    def t_s(self) -> float:
        return self.quad.t_s

    @property
    def scenario_t_s(self) -> float | None:
        """Scenario time of the current step (None before its time reference, e.g. take-off)."""
        origin_s = self.scenario_clock.origin_s
        if origin_s is None:
            return None
        t_s = self.quad.t_s - origin_s
        return t_s - self.scenario_delay_s if self.scenario_delay_s else t_s

    @property
    def manual_force_ned_n(self) -> np.ndarray:
        """The hand's force (world NED, N), added to the scenario's."""
        return np.array(self._manual)

    @property
    def force_ext_ned_n(self) -> np.ndarray:
        """Scenario + manual external force (world NED, N) of the last step."""
        return np.array(self._force)

    @property
    def torque_ext_frd_nm(self) -> np.ndarray:
        """Scenario external torque (body FRD, N m) of the last step."""
        return np.array(self._torque)

    def set_manual_force(self, force_ned_n: Sequence[float]) -> None:
        """A hand on the vehicle (world NED, N), added to the scenario's force until changed."""
        fx, fy, fz = (float(v) for v in force_ned_n)
        self._manual = (fx, fy, fz)

    def advance_to(self, t_s: float) -> int:
        """Run fixed steps until simulation time reaches t_s (to within half a step); return the count."""
        n = int((t_s - self.quad.t_s) / self.quad.dt_s + 0.5)
        step = self.step
        for _ in range(n):
            step()
        return max(n, 0)

    def step(self) -> None:
        raise NotImplementedError

    def _scenario_force(self, t_s: float | None) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """Scenario.force_at on floats, the same arithmetic (0 + sum of weight x force of active pushes)."""
        fx = fy = fz = tx = ty = tz = 0.0
        if t_s is not None and self._pushes_from_s < t_s < self._pushes_to_s:
            for start, end, ramp, px, py, pz, qx, qy, qz in self._pushes:
                if t_s <= start or t_s >= end:
                    continue
                w = 1.0 if ramp <= 0.0 else min(1.0, (t_s - start) / ramp, (end - t_s) / ramp)
                if w > 0.0:
                    fx += w * px
                    fy += w * py
                    fz += w * pz
                    tx += w * qx
                    ty += w * qy
                    tz += w * qz
        return (fx, fy, fz), (tx, ty, tz)

    def _apply_external(self, armed: bool) -> None:
        """The scenario's and the hand's force and torque on the rigid body for the coming step."""
        quad = self.quad
        clock = self.scenario_clock
        if clock.origin_s is None:  # before the time reference (take-off): watch for it
            clock.update(quad.t_s, armed, -quad._p[2])
        if self._pushes:
            force, torque = self._scenario_force(self.scenario_t_s)
            manual = self._manual
            force = (force[0] + manual[0], force[1] + manual[1], force[2] + manual[2])
        else:
            force, torque = self._manual, self._torque
        if force is not self._force:
            if force != self._force or torque != self._torque:
                quad._f_ext = list(force)
                quad._tau_ext = list(torque)
            self._force, self._torque = force, torque

    def _after_step(self) -> None:
        """The truth row and the mocap frame due after a step."""
        quad = self.quad
        t_s = quad.t_s
        if self.truth_sink is not None and t_s + 1e-9 >= self._next_truth_s:
            self._next_truth_s += TRUTH_PERIOD_S
            self.truth_sink(self.truth_row())
        mocap = self.mocap
        if t_s + 1e-9 >= mocap._next_capture_s and self.mocap_sink is not None:  # mocap.due(t_s)
            self.mocap_sink(mocap.capture_floats(t_s, quad._p, quad._r))

    def _status(self) -> tuple[float, int, int, int]:
        """(thrust_norm_cmd, armed, custom_mode, landed_state) for the truth row."""
        raise NotImplementedError

    def read_accel(self, dt_s: float) -> tuple[float, float, float]:
        """The accelerometer now (specific force, body FRD, m/s^2), averaged over dt_s."""
        quad = self.quad
        return self.imu.read_accel(quad.specific_force_floats(), quad.rotor_angle_rad, quad.mean_rotor_speed_rad_s, dt_s)

    def truth_row(self) -> tuple[float, ...]:
        """The current ground truth, in the order of TRUTH_COLUMNS."""
        quad = self.quad
        qw, qx, qy, qz = quat_wxyz_from_matrix(quad._r)
        return (
            quad.t_s,
            *quad._p,
            *quad._v,
            *quad._a,
            qw, qx, qy, qz,
            *quad._w,
            *self._force,
            *self._torque,
            *quad._f_drag,
            *(quad._signals or _MOTORS_OFF),
            *quad._rotor,
            *self._status(),
        )  # fmt: skip


class Simulation(_World):
    """The standalone vehicle: advance with `advance_to(t_s)` or `step()`; feed it setpoints,
    commands and parameters in between."""

    def __init__(
        self,
        config: SimConfig,
        scenario: Scenario | None = None,
        truth_sink: TruthSink | None = None,
        mocap_sink: MocapSink | None = None,
        *,
        spawn_ned_m: Sequence[float] = (0.0, 0.0, 0.0),
        scenario_delay_s: float = 0.0,
    ) -> None:
        self.autopilot = Autopilot(config.px4, config.autopilot)
        self.vehicle = Multicopter(config, self.autopilot.px4, position_ned_m=spawn_ned_m)
        vehicle = self.vehicle
        super().__init__(config, vehicle.quad, vehicle.imu, scenario, truth_sink, mocap_sink, spawn_ned_m, scenario_delay_s)
        self._autopilot_every_steps = max(1, round(config.vehicle.physics_rate_hz / AUTOPILOT_RATE_HZ))
        self._state = _StateView(self.quad)
        self._last_cmd = None

    def on_setpoint(self, thrust_norm: float | None, rate_cmd_frd_rad_s: Sequence[float]) -> None:
        self.autopilot.on_setpoint(self.t_s, thrust_norm, rate_cmd_frd_rad_s)

    def command(self, command_id: int, params: Sequence[float]) -> int | None:
        return self.autopilot.command(self.t_s, command_id, params)

    def set_param(self, name: str, value: float | int) -> None:
        """Set an already validated PX4 parameter; the firmware takes it at once (as PX4's modules do
        on a parameter update). SimConfigError, and nothing changed, if the firmware cannot fly with it."""
        if name in FIRMWARE_PARAMS:
            self.vehicle.configure({**self.autopilot.px4, name: value})
        self.autopilot.set_param(name, value)

    def imu_sample(self) -> tuple[int, tuple[float, float, float], tuple[float, float, float]]:
        """(time_usec on the boot clock, accelerometer m/s^2, gyro rad/s), body FRD, for HIGHRES_IMU:
        the gyro sample the rate loop read last, the accelerometer averaged as PX4's IMU integration is."""
        return int(self.quad.t_s * 1e6), self.read_accel(IMU_INTEGRATION_S), self.vehicle.gyro_frd_rad_s

    def step(self) -> None:
        quad = self.quad
        if quad.steps % self._autopilot_every_steps == 0:
            autopilot = self.autopilot
            cmd = autopilot.update(quad.t_s, self._state)
            vehicle = self.vehicle
            if cmd is not self._last_cmd:  # commands are immutable: the same one needs no update
                self._last_cmd = cmd
                vehicle.set_setpoint(cmd.thrust_norm, cmd.rate_cmd_frd_rad_s)
            vehicle.landed = autopilot.maybe_landed
        self._apply_external(self.autopilot.armed)
        self.vehicle.step()
        self._after_step()

    def _status(self) -> tuple[float, int, int, int]:
        autopilot = self.autopilot
        return self.vehicle.thrust_norm, int(autopilot.armed), autopilot.custom_mode, autopilot.landed_state


class HilSimulation(_World):
    """The airframe with its motors commanded from outside (PX4's HIL_ACTUATOR_CONTROLS); see the
    module docstring for the interface."""

    def __init__(
        self,
        config: SimConfig,
        scenario: Scenario | None = None,
        truth_sink: TruthSink | None = None,
        mocap_sink: MocapSink | None = None,
        *,
        spawn_ned_m: Sequence[float] = (0.0, 0.0, 0.0),
        scenario_delay_s: float = 0.0,
    ) -> None:
        quad = Quadrotor(config.vehicle, position_ned_m=spawn_ned_m)
        imu = Imu(config.imu, config.vehicle.rotor_max_speed_rad_s)
        super().__init__(config, quad, imu, scenario, truth_sink, mocap_sink, spawn_ned_m, scenario_delay_s)
        # their own noise streams (keys 2, 3 after the IMU's gyro and accelerometer)
        self.mag = Magnetometer(config.mag, NormalStream(config.imu.seed, 2))
        self.baro = Barometer(config.baro, NormalStream(config.imu.seed, 3))
        # the specific force and body rate summed over the steps since the last IMU reading (body FRD)
        self._imu_sum = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        self._imu_steps = 0
        self.armed = False
        self.custom_mode = 0  # PX4's, for the truth log (HEARTBEAT.custom_mode)
        self.landed_state = 0  # PX4's MAV_LANDED_STATE, for the truth log

    def set_actuator_controls(self, controls: Sequence[float], armed: bool) -> None:
        """PX4's motor outputs (HIL_ACTUATOR_CONTROLS.controls, 0..1, its motor order; the first 4
        are used) and whether it is armed; held until the next call."""
        self.armed = bool(armed)
        self.quad.set_motor_commands([float(u) for u in controls[:4]] if self.armed else None)

    def read_imu(self, dt_s: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(gyro rad/s, accelerometer m/s^2), body FRD, of the interval since the last reading (dt_s,
        the HIL_SENSOR period): the mean of the true rate and specific force over its steps, as an
        IMU integrates them (an impulse such as a touchdown is not lost between two samples), with
        the noise of that interval; the instantaneous truth if no step was made since."""
        quad = self.quad
        n = self._imu_steps
        if n:
            s = self._imu_sum
            rate = (s[0] / n, s[1] / n, s[2] / n)
            force = (s[3] / n, s[4] / n, s[5] / n)
            self._imu_sum = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
            self._imu_steps = 0
        else:
            rate, force = quad._w, quad.specific_force_floats()
        angle, speed = quad.rotor_angle_rad, quad.mean_rotor_speed_rad_s
        return self.imu.read_gyro(rate, angle, speed, dt_s), self.imu.read_accel(force, angle, speed, dt_s)

    def read_mag(self, dt_s: float) -> tuple[float, float, float]:
        """The magnetometer (body FRD, gauss), averaged over dt_s."""
        return self.mag.read(self.quad._r, dt_s)

    def read_baro(self, dt_s: float) -> tuple[float, float, float]:
        """The barometer: (abs_pressure hPa, pressure_alt m AMSL, temperature degC), averaged over dt_s."""
        return self.baro.read(-self.quad._p[2], dt_s)

    def step(self) -> None:
        self._apply_external(self.armed)
        quad = self.quad
        quad.step()
        wx, wy, wz = quad._w
        fx, fy, fz = quad.specific_force_floats()
        s = self._imu_sum
        s[0] += wx
        s[1] += wy
        s[2] += wz
        s[3] += fx
        s[4] += fy
        s[5] += fz
        self._imu_steps += 1
        self._after_step()

    def _status(self) -> tuple[float, int, int, int]:
        return math.nan, int(self.armed), self.custom_mode, self.landed_state
