"""The accelerometer's measurement function h(x), one state at a time and batched over sigma points.

An accelerometer reads the specific force, the acceleration but for gravity, in body FRD:
    h(x) = Rᵀ(q) (v̇ − g e3) = Rᵀ(q) (f − D_drag v)/m − c e3      (m/s²; ≈ (0, 0, −g) at hover)
from the process model v̇ = g e3 − c R e3 + (f − D_drag v)/m, with q = q_ref ⊗ exp(δθ) and c the
mass-normalized collective thrust the predict to the sample's time used. It is linear in velocity
and force and nonlinear in the attitude error δθ, so the filter takes it through the sigma points.
Not modelled: the accelerometer's offset from the centre of mass (ω̇ × r + ω × (ω × r): 0.05 m/s²
at 1 rad/s² and 5 cm), its bias (see ErrorStateUKF.update_imu) and its few-ms filter delay.
"""

from __future__ import annotations

import numpy as np

from groundstation import frames
from groundstation.estimation.layout import ATT, FORCE, VEL
from groundstation.estimation.model import ModelParams

N_ACCEL = 3


def measure(x, q_ref, thrust_m_s2: float, params: ModelParams) -> np.ndarray:
    """h(x): specific force, body FRD m/s², for one state (18,) or a batch (N, 18)."""
    q = frames.quat_mul(q_ref, frames.quat_exp(x[..., ATT]))
    accel_ned = (x[..., FORCE] - params.drag_ns_per_m * x[..., VEL]) / params.mass_kg
    return frames.rotate(frames.quat_conj(q), accel_ned) - thrust_m_s2 * frames.E3
