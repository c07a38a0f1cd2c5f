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
from groundstation.estimation.layout import ATT, FORCE, N_STATE, VEL
from groundstation.estimation.model import ModelParams

N_ACCEL = 3


def measure(x, q_ref, thrust_m_s2: float, params: ModelParams) -> np.ndarray:
    """h(x): specific force, body FRD m/s², for one state (18,) or a batch (N, 18)."""
    q = frames.quat_mul(q_ref, frames.quat_exp(x[..., ATT]))
    accel_ned = (x[..., FORCE] - params.drag_ns_per_m * x[..., VEL]) / params.mass_kg
    return frames.rotate(frames.quat_conj(q), accel_ned) - thrust_m_s2 * frames.E3


def _rotation_terms() -> np.ndarray:
    """C (3, 36): R(e) − I of frames.quat_to_rotmat is a quadratic form in e = (w, x, y, z) with
    no constant and no w² term, so Rᵀ(e) u − u = C @ (e_j e_k u_b), rows (j·3 + k − 1)·3 + b for
    j = 0..3, k = 1..3 (the products e ⊗ e[1:], one numpy call; a pair met twice, as x·y and
    y·x, carries its coefficient once). The coefficients come from quat_to_rotmat itself, by
    polarization (exact: small integers)."""
    def quadratic(q):
        return frames.quat_to_rotmat(np.asarray(q, float)) - np.eye(3)

    unit = np.eye(4)
    C = np.zeros((3, 4, 3, 3))  # [a, j, k − 1, b]
    for j in range(4):
        for k in range(max(j, 1), 4):
            c = quadratic(unit[j]) if j == k else (quadratic(unit[j] + unit[k]) - quadratic(unit[j])
                                                   - quadratic(unit[k]))
            C[:, j, k - 1, :] = c.T  # Rᵀ: (Rᵀ u)_a = Σ_b R_ba u_b
    assert not np.any(quadratic(unit[0]))  # w² is not in R − I: e ⊗ e[1:] has every product needed
    return C.reshape(3, 36)


_C = _rotation_terms()
_TINY = 1e-300  # a floor for |δθ|/2 where δθ itself is zero (so is then its exp's vector part)


class BatchedAccel:
    """measure() for all sigma points (18, n) at once, regrouped for few numpy calls (~20):
    Rᵀ(q_ref ⊗ e) w = Rᵀ(e) Rᵀ(q_ref) w with e = exp(δθ); u = Rᵀ(q_ref) (f − D v)/m and the
    half rotation vectors δθ/2 are linear in the state (one matmul by a 6x18 matrix whose
    rotation part is set per update), and Rᵀ(e) u is a quadratic form in e (_rotation_terms)."""

    def __init__(self, params: ModelParams, n_points: int):
        self._n = n_points
        self._quats = np.empty((4, n_points))  # exp(δθ) per point, (w, x, y, z) rows
        self._linear = np.zeros((2 * N_ACCEL, N_STATE))
        self._linear[3:, ATT] = 0.5 * np.eye(3)
        self.set_params(params)

    def set_params(self, params: ModelParams) -> None:
        self._inv_mass = 1.0 / params.mass_kg
        self._drag_over_mass = -params.drag_ns_per_m / params.mass_kg

    def measure(self, sigmas: np.ndarray, q_ref: np.ndarray, thrust_m_s2: float) -> np.ndarray:
        """h (3, n), body FRD m/s², of the sigma points `sigmas` (18, n), one a column."""
        w, x, y, z = q_ref.tolist()  # Rᵀ(q_ref), world NED → q_ref's body axes, from floats
        r_ref_t = np.array(((1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)),
                            (2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)),
                            (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))))
        lin = self._linear
        np.multiply(r_ref_t, self._drag_over_mass, out=lin[:3, VEL])  # −Rᵀ D/m: column j by D_j/m
        np.multiply(r_ref_t, self._inv_mass, out=lin[:3, FORCE])
        out = lin @ sigmas
        u, half = out[:3], out[3:]
        # exp(δθ) = (cos |δθ/2|, δθ/2 · sin|δθ/2| / |δθ/2|)
        angle = np.sqrt((half * half).sum(axis=0))
        e = self._quats
        np.cos(angle, out=e[0])
        scale = np.sin(angle)
        scale /= np.maximum(angle, _TINY)
        np.multiply(half, scale, out=e[1:])
        n = self._n
        products = (e[:, None, :] * e[None, 1:, :]).reshape(12, 1, n) * u[None]  # [j·3 + k − 1, b, point]
        h = u + _C @ products.reshape(36, n)
        h[2] -= thrust_m_s2
        return h
