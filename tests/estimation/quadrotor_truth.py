"""Ground truth for the estimator tests: a rigid-body quadrotor integrated with RK4 at a fine step,
written independently of the estimator's discretisation (continuous-time equations only).

v̇ = g e3 − c R(q) e3 + (f − D v)/m (NED; D the vehicle's own drag per world axis),
q̇ = ½ q ⊗ (0, ω), ω̇ = (ω_cmd − (ω + b))/T2 + I⁻¹τ (FRD, T2 per axis; b is the onboard gyro's bias,
which the rate loop sees as a rate offset), ċ = (c_cmd − c)/T1; commands are held constant over each
control interval. The accelerometer reads Rᵀ(q)(v̇ − g e3), v̇ from these same equations.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from groundstation import frames
from groundstation.estimation import ImuSample
from groundstation.types import Pose


@dataclass
class Quadrotor:
    mass_kg: float
    inertia_kg_m2: np.ndarray
    thrust_time_constant_s: float
    rate_time_constant_s: np.ndarray  # (3,) per body FRD axis
    position_ned_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    velocity_ned_m_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    q_frd_to_ned: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    rates_frd_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    thrust_m_s2: float = frames.GRAVITY_M_S2
    force_ned_n: np.ndarray = field(default_factory=lambda: np.zeros(3))
    torque_frd_nm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gyro_bias_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    drag_ns_per_m: np.ndarray = field(default_factory=lambda: np.zeros(3))  # per world NED axis

    @classmethod
    def from_config(cls, vehicle) -> "Quadrotor":
        return cls(vehicle.mass_kg, np.asarray(vehicle.inertia_kg_m2, float),
                   vehicle.motor_time_constant_s, np.asarray(vehicle.rate_time_constant_s, float),
                   drag_ns_per_m=np.asarray(vehicle.drag_ns_per_m, float))

    def _deriv(self, s: np.ndarray, thrust_cmd: float, rates_cmd: np.ndarray) -> np.ndarray:
        v, q, w, c = s[3:6], s[6:10], s[10:13], s[13]
        d = np.empty_like(s)
        d[0:3] = v
        d[3:6] = (frames.GRAVITY_M_S2 * frames.E3 - c * frames.body_z_ned(q)
                  + (self.force_ned_n - self.drag_ns_per_m * v) / self.mass_kg)
        d[6:10] = 0.5 * frames.quat_mul(q, np.concatenate(([0.0], w)))
        d[10:13] = (rates_cmd - w - self.gyro_bias_rad_s) / self.rate_time_constant_s + self.torque_frd_nm / self.inertia_kg_m2
        d[13] = (thrust_cmd - c) / self.thrust_time_constant_s
        return d

    def _state(self) -> np.ndarray:
        return np.concatenate((self.position_ned_m, self.velocity_ned_m_s, self.q_frd_to_ned,
                               self.rates_frd_rad_s, [self.thrust_m_s2]))

    def step(self, dt_s: float, thrust_cmd_m_s2: float, rates_cmd_frd_rad_s, substeps: int = 4) -> None:
        rates_cmd = np.asarray(rates_cmd_frd_rad_s, float)
        s = self._state()
        h = dt_s / substeps
        for _ in range(substeps):
            k1 = self._deriv(s, thrust_cmd_m_s2, rates_cmd)
            k2 = self._deriv(s + 0.5 * h * k1, thrust_cmd_m_s2, rates_cmd)
            k3 = self._deriv(s + 0.5 * h * k2, thrust_cmd_m_s2, rates_cmd)
            k4 = self._deriv(s + h * k3, thrust_cmd_m_s2, rates_cmd)
            s = s + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            s[6:10] = frames.quat_normalize(s[6:10])
        self.position_ned_m, self.velocity_ned_m_s = s[0:3], s[3:6]
        self.q_frd_to_ned, self.rates_frd_rad_s, self.thrust_m_s2 = s[6:10], s[10:13], float(s[13])

    def specific_force_frd_m_s2(self) -> np.ndarray:
        """What an ideal accelerometer at the centre of mass reads now: Rᵀ(v̇ − g e3), body FRD."""
        accel_ned = self._deriv(self._state(), self.thrust_m_s2, np.zeros(3))[3:6]  # v̇ needs no command
        return frames.rotate(frames.quat_conj(self.q_frd_to_ned), accel_ned - frames.GRAVITY_M_S2 * frames.E3)

    def imu(self, t_s: float, rng: np.random.Generator, sigma_m_s2: float) -> ImuSample:
        """An accelerometer sample: the ideal specific force plus white noise σ per axis."""
        return ImuSample(t_s, self.specific_force_frd_m_s2() + rng.normal(0.0, sigma_m_s2, 3))

    def pose(self, t_s: float, rng: np.random.Generator, position_sigma_m: float,
             attitude_sigma_rad: float) -> Pose:
        """A mocap sample: position plus white noise, attitude times a small random rotation."""
        noise_q = frames.quat_exp(rng.normal(0.0, attitude_sigma_rad, 3))
        return Pose(t_s, self.position_ned_m + rng.normal(0.0, position_sigma_m, 3),
                    frames.quat_normalize(frames.quat_mul(self.q_frd_to_ned, noise_q)))


def hover_command(vehicle: Quadrotor, hold_ned_m: np.ndarray, yaw_rad: float = 0.0):
    """Near-hover position/attitude controller on the true state (the paper's Sec. III structure):
    position as a 2nd-order system (T4 = 0.6 s, ζ = 0.8), attitude error decaying with T3 = 0.12 s.
    Returns (thrust m/s², rates FRD rad/s)."""
    t4, zeta, t3 = 0.6, 0.8, 0.12
    accel_ned = (hold_ned_m - vehicle.position_ned_m) / t4**2 - 2 * zeta / t4 * vehicle.velocity_ned_m_s
    thrust_vec = frames.GRAVITY_M_S2 * frames.E3 - accel_ned  # = c·R e3, the specific thrust wanted
    thrust = float(np.linalg.norm(thrust_vec))
    q = vehicle.q_frd_to_ned
    z_body, z_want = frames.body_z_ned(q), thrust_vec / thrust
    tilt_error_ned = np.cross(z_body, z_want)  # rotation (small-angle) taking the body z to the wanted one
    rates = frames.rotate(frames.quat_conj(q), tilt_error_ned) / t3
    rates[2] += frames.wrap_pi(yaw_rad - frames.yaw_of(q)) / 0.5
    return thrust * float(z_body @ z_want), rates


# a vehicle unlike the default model: rotor drag (horizontal and vertical differ) and PX4-like rate
# loops (yaw much slower than roll and pitch)
DRAG_NS_PER_M = np.array([0.35, 0.35, 0.6])
RATE_T2_FRD_S = np.array([0.04, 0.06, 0.25])

POSE_SIGMA_M = 0.0005  # the mocap the ground station is tuned for: 0.5 mm and 0.1° per axis
POSE_SIGMA_RAD = np.deg2rad(0.1)


def fly(estimator, vehicle: Quadrotor, duration_s: float, command, rng, rate_hz: float = 100.0,
        position_sigma_m: float = POSE_SIGMA_M, attitude_sigma_rad: float = POSE_SIGMA_RAD,
        substeps: int = 2, imu_sigma_m_s2: float | None = None):
    """Closed loop from the estimator's time on: each tick `command(t_s, vehicle)` gives
    (thrust m/s², rates FRD) held over the tick, truth steps, the estimator predicts with those
    inputs and fuses the new pose. With `imu_sigma_m_s2` (0: ideal) it also fuses an accelerometer
    sample half a tick before each pose, predicting to it first, as the loop does (imu.py).
    Yields (t_s, vehicle, estimator state) after every pose update."""
    dt_s = 1.0 / rate_hz
    t0_s = estimator.t_s
    for k in range(1, int(round(duration_s * rate_hz)) + 1):
        t_s = t0_s + k * dt_s
        thrust, rates = command(t_s - dt_s, vehicle)
        if imu_sigma_m_s2 is None:
            vehicle.step(dt_s, thrust, rates, substeps)
        else:
            half = max(1, substeps // 2)  # the same RK4 step as without the sample
            vehicle.step(0.5 * dt_s, thrust, rates, half)
            estimator.predict(t_s - 0.5 * dt_s, thrust, rates)
            estimator.update_imu(vehicle.imu(t_s - 0.5 * dt_s, rng, imu_sigma_m_s2))
            vehicle.step(0.5 * dt_s, thrust, rates, max(1, substeps - half))
        estimator.predict(t_s, thrust, rates)
        estimator.update(vehicle.pose(t_s, rng, position_sigma_m, attitude_sigma_rad))
        yield t_s, vehicle, estimator.state()


def attitude_error_deg(q_true: np.ndarray, q_est: np.ndarray) -> float:
    """Angle of the rotation between two attitudes, in degrees."""
    return float(np.rad2deg(np.linalg.norm(frames.quat_log(frames.quat_mul(frames.quat_conj(q_true), q_est)))))
