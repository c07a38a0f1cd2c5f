"""Process model, process noise and measurement functions, batched over sigma points.

Frames: position, velocity and force in world NED; rates, attitude error and torque in body FRD.
Inputs are interval averages over one step: the mass-normalized collective thrust (m/s², along
−body z) after the motor lag, and the commanded body rates (FRD).

Translation: v̇ = g e3 − c R e3 + (f − D_drag v)/m, with D_drag the vehicle's own linear drag per
world axis (N·s/m), so that f is the external force only. Rotation: the onboard rate loop is a
first-order response per body axis, ω̇ = (ω_cmd − ω)/T2 + I⁻¹τ (T2 per FRD axis: PX4's yaw loop is
much slower than roll and pitch).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from groundstation import frames
from groundstation.config import EstimatorConfig, VehicleConfig
from groundstation.estimation.layout import ATT, FORCE, MEASURED, N_STATE, POS, RATES, TORQUE, VEL


@dataclass(frozen=True)
class ModelParams:
    mass_kg: float
    inertia_kg_m2: np.ndarray  # (3,) principal moments about body FRD x, y, z
    thrust_time_constant_s: float  # T1, motor lag
    rate_time_constant_s: np.ndarray  # (3,) T2 per body FRD axis, the onboard rate loop
    drag_ns_per_m: np.ndarray  # (3,) the vehicle's own linear drag per world NED axis (N·s/m)

    @classmethod
    def from_config(cls, vehicle: VehicleConfig) -> "ModelParams":
        return cls(vehicle.mass_kg, np.asarray(vehicle.inertia_kg_m2, float), vehicle.motor_time_constant_s,
                   _triple(vehicle.rate_time_constant_s, "rate_time_constant_s", positive=True),
                   _triple(vehicle.drag_ns_per_m, "drag_ns_per_m", positive=False))

    def with_drag(self, drag_ns_per_m) -> "ModelParams":
        return dataclasses.replace(self, drag_ns_per_m=_triple(drag_ns_per_m, "drag_ns_per_m", positive=False))

    def with_rate_time_constants(self, rate_time_constant_frd_s) -> "ModelParams":
        return dataclasses.replace(self, rate_time_constant_s=_triple(
            rate_time_constant_frd_s, "rate_time_constant_s", positive=True))


def _triple(values, name: str, positive: bool) -> np.ndarray:
    """(3,) finite floats, each > 0 (positive) or >= 0; one number stands for all three axes."""
    out = np.broadcast_to(np.asarray(values, float), (3,)).copy()
    if not np.all(np.isfinite(out)) or np.any(out <= 0.0 if positive else out < 0.0):
        raise ValueError(f"{name} = {out.tolist()}: expected 3 finite numbers {'>' if positive else '>='} 0")
    return out


def lag_factors(dt_s: float, tau_s: float) -> tuple[float, float]:
    """(e^(−dt/τ), (1 − e^(−dt/τ))·τ/dt): a first-order lag's decay over dt and its interval-mean gain
    (plain floats and math: estimation.kernel compiles it)."""
    # scalars: math is ~20x cheaper than numpy here; expm1 keeps the mean gain exact near dt → 0
    return math.exp(-dt_s / tau_s), -math.expm1(-dt_s / tau_s) * tau_s / dt_s


def rate_lag_factors(dt_s: float, rate_time_constant_s) -> tuple[tuple, tuple]:
    """lag_factors per body axis: ((decay x, y, z), (interval-mean gain x, y, z))."""
    decay, gain = zip(*(lag_factors(dt_s, tau) for tau in rate_time_constant_s.tolist()))
    return decay, gain


def drag_factors(dt_s: float, drag_ns_per_m, mass_kg: float) -> tuple[tuple, tuple, tuple]:
    """The exact step of v̇ = a − (D/m)·v with a held constant, per world axis:
    v' = decay·v + φ1·a and p' = p + φ1·v + φ2·a, with decay = e^(−k dt), φ1 = (1 − decay)/k and
    φ2 = (dt − φ1)/k, k = D/m. Returns ((decay), (φ1), (φ2)), 3 floats each; D = 0 gives exactly
    (1, dt, dt²/2), today's constant-acceleration step."""
    decay, phi1, phi2 = zip(*(drag_step(dt_s, drag, mass_kg) for drag in drag_ns_per_m.tolist()))
    return decay, phi1, phi2


def drag_step(dt_s: float, drag_ns_per_m: float, mass_kg: float) -> tuple[float, float, float]:
    """drag_factors for one axis: (decay, φ1, φ2). Plain floats and math (estimation.kernel compiles it)."""
    x = drag_ns_per_m / mass_kg * dt_s
    if x < 1e-3:  # the series: (x + expm1(−x))/x² loses 2ε/x to cancellation (exact at x = 0)
        g1 = 1.0 - x / 2.0 + x * x / 6.0 - x * x * x / 24.0
        g2 = 0.5 - x / 6.0 + x * x / 24.0 - x * x * x / 120.0
    else:
        em = math.expm1(-x)
        g1, g2 = -em / x, (x + em) / (x * x)
    return math.exp(-x), g1 * dt_s, g2 * dt_s * dt_s


def first_order(start, target, dt_s: float, tau_s: float):
    """Exact step of y' = (target − y)/τ with constant target: (y at dt, mean of y over [0, dt])."""
    decay, mean_gain = lag_factors(dt_s, tau_s)
    offset = start - target
    return target + offset * decay, target + offset * mean_gain


def rate_response(rates_frd_rad_s, torque_frd_nm, rates_cmd_frd_rad_s, dt_s, params: ModelParams):
    """(rates at dt, interval-mean rates), both FRD rad/s, for the onboard rate loop (T2 per axis).

    An external torque shifts the loop's steady state: ω_ss = ω_cmd + T2·I⁻¹τ, per axis."""
    t2 = params.rate_time_constant_s
    steady = rates_cmd_frd_rad_s + t2 * torque_frd_nm / params.inertia_kg_m2
    decay, gain = rate_lag_factors(dt_s, t2)
    offset = rates_frd_rad_s - steady
    return steady + offset * np.array(decay), steady + offset * np.array(gain)


def reference_after(x_mean, q_ref, dt_s, rates_cmd_frd_rad_s, params: ModelParams) -> np.ndarray:
    """q_ref rotated by the mean state's interval-mean rate: the attitude reference after a step."""
    _, rates_mean = rate_response(x_mean[RATES], x_mean[TORQUE], rates_cmd_frd_rad_s, dt_s, params)
    return frames.quat_normalize(frames.quat_mul(q_ref, frames.quat_exp(rates_mean * dt_s)))


def propagate(x, dt_s, thrust_mean_m_s2, rates_cmd_frd_rad_s, q_ref, q_ref_next, params: ModelParams):
    """States (N, 18) after dt_s; attitude errors re-expressed about q_ref_next."""
    rates_next, rates_mean = rate_response(x[:, RATES], x[:, TORQUE], rates_cmd_frd_rad_s, dt_s, params)
    half_turn = frames.quat_exp(rates_mean * (0.5 * dt_s))
    # the thrust axis at mid-interval is its second-order-accurate average over a turning step
    q_mid = frames.quat_mul(frames.quat_mul(q_ref, frames.quat_exp(x[:, ATT])), half_turn)
    q_next = frames.quat_mul(q_mid, half_turn)
    # the acceleration but for the vehicle's own drag, which the exact linear step below applies
    accel_ned = (frames.GRAVITY_M_S2 * frames.E3 - thrust_mean_m_s2 * frames.body_z_ned(q_mid)
                 + x[:, FORCE] / params.mass_kg)
    decay, phi1, phi2 = (np.array(v) for v in drag_factors(dt_s, params.drag_ns_per_m, params.mass_kg))
    out = np.empty_like(x)
    out[:, POS] = x[:, POS] + x[:, VEL] * phi1 + phi2 * accel_ned
    out[:, VEL] = x[:, VEL] * decay + phi1 * accel_ned
    out[:, RATES] = rates_next
    out[:, ATT] = frames.quat_log(frames.quat_mul(frames.quat_conj(q_ref_next), q_next))
    out[:, FORCE] = x[:, FORCE]  # force and torque are random walks: their mean stays
    out[:, TORQUE] = x[:, TORQUE]
    return out


def measure(x):
    """h(x) = [position NED m, attitude error FRD rad], for one state (18,) or a batch (N, 18)."""
    return x[..., MEASURED]


def process_noise(dt_s: float, cfg: EstimatorConfig) -> np.ndarray:
    """Q (18, 18) for one step: white acceleration noise on the (position, velocity) and
    (attitude, rate) pairs, white rate-of-change noise on force and torque."""
    q = np.zeros((N_STATE, N_STATE))
    eye = np.eye(3)
    for (lo, hi), sigma in (((POS, VEL), cfg.accel_noise_m_s2),
                            ((ATT, RATES), cfg.angular_accel_noise_rad_s2)):
        s2 = sigma**2
        q[lo, lo] = eye * s2 * dt_s**3 / 3.0
        q[lo, hi] = q[hi, lo] = eye * s2 * dt_s**2 / 2.0
        q[hi, hi] = eye * s2 * dt_s
    q[FORCE, FORCE] = eye * cfg.force_noise_n_per_sqrt_s**2 * dt_s
    q[TORQUE, TORQUE] = eye * cfg.torque_noise_nm_per_sqrt_s**2 * dt_s
    return q


def process_noise_terms(cfg: EstimatorConfig) -> np.ndarray:
    """(3, 18, 18) matrices Q₁, Q₂, Q₃ with process_noise(dt) = Q₁·dt + Q₂·dt² + Q₃·dt³."""
    terms = np.zeros((3, N_STATE, N_STATE))
    eye = np.eye(3)
    for (lo, hi), sigma in (((POS, VEL), cfg.accel_noise_m_s2),
                            ((ATT, RATES), cfg.angular_accel_noise_rad_s2)):
        s2 = sigma**2
        terms[2][lo, lo] = eye * s2 / 3.0
        terms[1][lo, hi] = terms[1][hi, lo] = eye * s2 / 2.0
        terms[0][hi, hi] = eye * s2
    terms[0][FORCE, FORCE] = eye * cfg.force_noise_n_per_sqrt_s**2
    terms[0][TORQUE, TORQUE] = eye * cfg.torque_noise_nm_per_sqrt_s**2
    return terms


# ---- the mean's attitude in floats: ForceEstimator's pose update and reset -----------------------
# (numpy costs ~1 µs per call on a 4-vector, a float operation ~30 ns; the sigma points' maths is
# estimation.kernel's, compiled.) The equivalence tests check these against the generic versions.

def fold_attitude(q_ref, dtheta) -> np.ndarray:
    """frames.quat_normalize(q_ref ⊗ exp(δθ)) for one attitude (fold_attitude_f)."""
    return np.array(fold_attitude_f(*q_ref.tolist(), *dtheta.tolist()))


def fold_attitude_f(w, x, y, z, vx, vy, vz) -> tuple:
    """fold_attitude on floats, q_ref = (w, x, y, z) and δθ = (vx, vy, vz) (frames.quat_exp_f,
    quat_mul_f and quat_normalize_f written out: this runs on every update; estimation.kernel
    compiles this same function)."""
    angle = math.sqrt(vx * vx + vy * vy + vz * vz)
    half = 0.5 * angle
    scale = 0.5 - angle * angle / 48.0 if angle < 1e-8 else math.sin(half) / angle
    c, ex, ey, ez = math.cos(half), vx * scale, vy * scale, vz * scale
    qw = w * c - x * ex - y * ey - z * ez
    qx = w * ex + x * c + y * ez - z * ey
    qy = w * ey - x * ez + y * c + z * ex
    qz = w * ez + x * ey - y * ex + z * c
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    if qw < 0.0:
        n = -n
    return (qw / n, qx / n, qy / n, qz / n)


def attitude_error_f(rw, rx, ry, rz, qw, qx, qy, qz) -> tuple:
    """frames.quat_log(q_ref* ⊗ q) for one attitude, in floats: q_ref = (rw, rx, ry, rz), q = (qw,
    qx, qy, qz) (the pose update's measurement; estimation.kernel compiles this function)."""
    # q_ref* ⊗ q, and its log without normalizing: 2 atan2(s, w) v/s does not depend on the
    # scale (nor, to round-off, does its small-angle limit 2v/w for a unit-norm product)
    w = rw * qw + rx * qx + ry * qy + rz * qz
    x = rw * qx - rx * qw - ry * qz + rz * qy
    y = rw * qy + rx * qz - ry * qw - rz * qx
    z = rw * qz - rx * qy + ry * qx - rz * qw
    if w < 0.0:  # the w ≥ 0 hemisphere
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    scale = 2.0 / w if s < 1e-8 else 2.0 * math.atan2(s, w) / s
    return (x * scale, y * scale, z * scale)
