"""Process model, process noise and measurement function, batched over sigma points.

Frames: position, velocity and force in world NED; rates, attitude error and torque in body FRD.
Inputs are interval averages over one step: the mass-normalized collective thrust (m/s², along
−body z) after the motor lag, and the commanded body rates (FRD).
"""

from __future__ import annotations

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
    rate_time_constant_s: float  # T2, onboard rate loop

    @classmethod
    def from_config(cls, vehicle: VehicleConfig) -> "ModelParams":
        return cls(vehicle.mass_kg, np.asarray(vehicle.inertia_kg_m2, float),
                   vehicle.motor_time_constant_s, vehicle.rate_time_constant_s)


def first_order(start, target, dt_s: float, tau_s: float):
    """Exact step of y' = (target − y)/τ with constant target: (y at dt, mean of y over [0, dt])."""
    decay = np.exp(-dt_s / tau_s)
    mean_gain = -np.expm1(-dt_s / tau_s) * tau_s / dt_s  # (1 − e^(−dt/τ))·τ/dt, exact near dt → 0
    offset = start - target
    return target + offset * decay, target + offset * mean_gain


def rate_response(rates_frd_rad_s, torque_frd_nm, rates_cmd_frd_rad_s, dt_s, params: ModelParams):
    """(rates at dt, interval-mean rates), both FRD rad/s, for the onboard rate loop (T2).

    An external torque shifts the loop's steady state: ω_ss = ω_cmd + T2·I⁻¹τ."""
    steady = rates_cmd_frd_rad_s + params.rate_time_constant_s * torque_frd_nm / params.inertia_kg_m2
    return first_order(rates_frd_rad_s, steady, dt_s, params.rate_time_constant_s)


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
    accel_ned = (frames.GRAVITY_M_S2 * frames.E3 - thrust_mean_m_s2 * frames.body_z_ned(q_mid)
                 + x[:, FORCE] / params.mass_kg)
    out = np.empty_like(x)
    out[:, POS] = x[:, POS] + x[:, VEL] * dt_s + 0.5 * dt_s**2 * accel_ned
    out[:, VEL] = x[:, VEL] + accel_ned * dt_s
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
