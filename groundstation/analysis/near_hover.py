"""Near-hover analysis of Section III: the closed loop of plant, position/attitude controller,
steady-state Kalman filter and admittance along one axis, and the separation of its eigenvalues.

Everything is built from the flight configuration (see `plant` for the two axis models). Where the
flight code goes beyond the paper, the analysis follows the flight code, so that it describes
what flies:

* feedforward (`[controller] feedforward`): the position loop (10) also feeds forward the
  reference velocity and acceleration, a_cmd = kp(x_r − x̂) + kd(ẋ_r − ẋ̂) + ẍ_r, where ẍ_r is the
  admittance's own acceleration, (26) — so the loop sees ξ_r and f̂, not only x_r;
* force compensation (`[controller] force_compensation`): a_cmd −= f̂/m.

Both make the controller u = K1 ŝ + K_ref ξ_r + K_f f̂, of which the paper's (22) u = K1 ŝ + K2 x_r
is the case K_ref = K2 C_ad, K_f = 0 (both flags off). Both terms act on ξ_r and f̂ only, so they
fill blocks above the diagonal of A_CL and leave its eigenvalues to the three diagonal blocks.

The desired trajectory x_d enters only through B_CL,2 and does not affect A_CL; it is left out.

The flight UKF itself is not the filter analysed here: like the paper, the analysis takes the
filter's model to be the plant (13)-(15). The flight filter's rotational model is the T2 rate loop
alone (no T1 torque state) and it estimates an external torque besides the force.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from groundstation.analysis import spectrum as sp
from groundstation.analysis.plant import AXIS_INDEX, Plant, plant
from groundstation.config import Config

# the three blocks agree with A_CL to round-off: anything above this is a modelling error
SEPARATION_TOLERANCE_REL = 1e-9


@dataclass(frozen=True)
class Controller:
    """u = K1 ŝ + K_ref ξ_r + K_f f̂: eq. (10)-(12) and (22), plus the flight code's extra terms."""

    K1: np.ndarray  # (1, n)
    K_ref: np.ndarray  # (1, 2)
    K_f: np.ndarray  # (1, 1)


@dataclass(frozen=True)
class Filter:
    """The augmented model (13)-(15), (23)-(24) and its steady-state gain L = [L1; L2], (17)-(18)."""

    A_K: np.ndarray
    B_K: np.ndarray
    C_K: np.ndarray
    Q_K: np.ndarray
    R: np.ndarray
    P: np.ndarray
    L: np.ndarray

    @property
    def L1(self) -> np.ndarray:
        return self.L[:-1]

    @property
    def L2(self) -> np.ndarray:
        return self.L[-1:]


@dataclass(frozen=True)
class Admittance:
    """ξ̇_r = A_ad ξ_r + B_ad f̂ (+ B_ad,2 x_d), x_r = C_ad ξ_r: eq. (26)-(27) from (19)."""

    A_ad: np.ndarray
    B_ad: np.ndarray
    C_ad: np.ndarray


@dataclass(frozen=True)
class NearHoverResult:
    """The model, A_CL (29) and the spectra of its three diagonal blocks and of itself."""

    axis: str
    feedforward: bool
    force_compensation: bool
    plant: Plant
    controller: Controller
    filter: Filter
    admittance: Admittance
    A_CL: np.ndarray
    blocks: tuple[sp.Spectrum, ...]  # controller (A + B K1), admittance (A_ad), filter (A_K − L C_K)
    closed_loop: sp.Spectrum
    mismatch_abs_per_s: float
    mismatch_rel: float
    construction_mismatch_rel: float  # A_CL from the blocks vs. by substitution, relative to max|A_CL|

    @property
    def separation_holds(self) -> bool:
        return self.mismatch_rel <= SEPARATION_TOLERANCE_REL and \
            self.construction_mismatch_rel <= SEPARATION_TOLERANCE_REL


def analyse(cfg: Config, axis: str = "x") -> NearHoverResult:
    p = plant(cfg, axis)
    adm = admittance(cfg, axis)
    ctl = controller(cfg, p, adm)
    kf = kalman_filter(p, cfg.estimator.force_noise_n_per_sqrt_s)
    a_cl = closed_loop(p, ctl, kf, adm)
    T = coordinate_change(p.A.shape[0])
    substituted = T @ closed_loop_original(p, ctl, kf, adm) @ T
    blocks_m = (("controller", p.A + p.B @ ctl.K1), ("admittance", adm.A_ad),
                ("filter", kf.A_K - kf.L @ kf.C_K))
    cl = sp.spectrum("closed loop", a_cl)
    # A_CL's scale for every block, so that "zero" means the same in a block and in A_CL
    scale = float(np.max(np.abs(cl.eigenvalues)))
    blocks = tuple(sp.spectrum(name, m, scale) for name, m in blocks_m)
    union = np.concatenate([b.eigenvalues for b in blocks])
    worst_abs, worst_rel = sp.mismatch(union, cl.eigenvalues)
    construction = float(np.max(np.abs(a_cl - substituted)) / np.max(np.abs(a_cl)))
    return NearHoverResult(axis, cfg.controller.feedforward, cfg.controller.force_compensation,
                           p, ctl, kf, adm, a_cl, blocks, cl, worst_abs, worst_rel, construction)


def admittance(cfg: Config, axis: str) -> Admittance:
    """(19) per axis: M ẍ_r = −D ẋ_r + K(x_d − x_r) + f̂, the same law as control/admittance.py."""
    a, i = cfg.admittance, AXIS_INDEX[axis]
    m_kg, d, k = a.mass_kg[i], a.damping_ns_per_m[i], a.stiffness_n_per_m[i]
    A_ad = np.array([[0.0, 1.0], [-k / m_kg, -d / m_kg]])
    B_ad = np.array([[0.0], [1.0 / m_kg]])
    C_ad = np.array([[1.0, 0.0]])
    return Admittance(A_ad, B_ad, C_ad)


def controller(cfg: Config, p: Plant, adm: Admittance) -> Controller:
    """The position loop (10) turned into u by the plant's inner stage (12), as in control/position.py."""
    c = cfg.controller
    kp = 1.0 / c.position_time_constant_s**2
    kd = 2.0 * c.position_damping_ratio / c.position_time_constant_s
    ff = 1.0 if c.feedforward else 0.0
    comp = 1.0 if c.force_compensation else 0.0
    n = p.A.shape[0]
    accel_per_state = np.zeros((1, n))
    accel_per_state[0, :2] = (-kp, -kd)  # the first two states are position and velocity
    # ẍ_r = A_ad[1] ξ_r + B_ad[1] f̂ (x_d = 0): the acceleration feedforward reads the admittance
    accel_per_ref = np.array([[kp, ff * kd]]) + ff * adm.A_ad[1:]
    accel_per_force = ff * adm.B_ad[1:] - comp * p.A_K1[1:2]  # A_K1[1] = 1/m
    return Controller(p.u_per_accel * accel_per_state + p.inner_feedback,
                      p.u_per_accel * accel_per_ref, p.u_per_accel * accel_per_force)


def kalman_filter(p: Plant, force_noise_n_per_sqrt_s: float) -> Filter:
    """(13)-(15) with ḟ = w6 (14), and the steady-state gain (17) from the CARE (18).

    (18) is the control CARE of the dual system (A_Kᵀ, C_Kᵀ), which scipy solves directly; R is
    diagonal (`plant.measurement_intensity`).
    ḟ's intensity is `force_noise_n_per_sqrt_s`², as the flight filter's random walk."""
    n = p.A.shape[0]
    A_K = np.block([[p.A, p.A_K1], [np.zeros((1, n + 1))]])  # (23)
    B_K = np.vstack([p.B, np.zeros((1, 1))])  # (23)
    C_K = np.hstack([p.C, np.zeros((p.C.shape[0], 1))])  # (24)
    Q_K = scipy.linalg.block_diag(p.Q, [[force_noise_n_per_sqrt_s**2]])
    # the same equation with the outputs scaled to unit noise (C̃ = R^-½ C_K, R̃ = I): mocap's R⁻¹
    # of ~1e8 against Q of ~1e3 otherwise makes scipy's balanced Schur reordering fail
    whiten = np.diag(1.0 / np.sqrt(np.diag(p.R)))
    P = scipy.linalg.solve_continuous_are(A_K.T, (whiten @ C_K).T, Q_K, np.eye(len(whiten)))
    L = P @ C_K.T @ np.linalg.inv(p.R)  # (17)
    return Filter(A_K, B_K, C_K, Q_K, p.R, P, L)


def closed_loop(p: Plant, ctl: Controller, kf: Filter, adm: Admittance) -> np.ndarray:
    """A_CL of (28)-(29) in l = (s, ξ_r, s − ŝ, f̂), derived by substitution.

    Differences from the printed (29): the (ξ_r, f̂) block is +B_ad (the printed −B_ad contradicts
    (19)/(26), where f̂ pushes the reference forwards), and the (s, ·) row carries B K_ref and B K_f
    for the flight code's feedforward and force compensation (B K2 C_ad and 0 without them).
    Neither changes the eigenvalues: the matrix is block upper triangular either way."""
    n = p.A.shape[0]
    BK1 = p.B @ ctl.K1
    return np.block([
        [p.A + BK1, p.B @ ctl.K_ref, -BK1, p.B @ ctl.K_f],
        [np.zeros((2, n)), adm.A_ad, np.zeros((2, n)), adm.B_ad],
        [np.zeros((n, n)), np.zeros((n, 2)), p.A - kf.L1 @ p.C, -p.A_K1],
        [np.zeros((1, n)), np.zeros((1, 2)), kf.L2 @ p.C, np.zeros((1, 1))],
    ])


def closed_loop_original(p: Plant, ctl: Controller, kf: Filter, adm: Admittance) -> np.ndarray:
    """The same closed loop in (s, ξ_r, ŝ, f̂): (20), (22), (25), (26) substituted as written, with
    f_E = x_d = 0. An independent check of `closed_loop`."""
    n = p.A.shape[0]
    # u = K1 ŝ + K_ref ξ_r + K_f f̂ as one row over (s, ξ_r, ŝ, f̂)
    u_row = np.hstack([np.zeros((1, n)), ctl.K_ref, ctl.K1, ctl.K_f])
    s_dot = np.hstack([p.A, np.zeros((n, n + 3))]) + p.B @ u_row
    xi_dot = np.hstack([np.zeros((2, n)), adm.A_ad, np.zeros((2, n)), adm.B_ad])
    # (25): ŝ_K' = (A_K − L C_K) ŝ_K + L C s + B_K u
    est_dot = np.hstack([kf.L @ p.C, np.zeros((n + 1, 2)), kf.A_K - kf.L @ kf.C_K]) + kf.B_K @ u_row
    return np.vstack([s_dot, xi_dot, est_dot])


def coordinate_change(n: int) -> np.ndarray:
    """T with l = T (s, ξ_r, ŝ, f̂); T is its own inverse, so A_CL = T A T."""
    T = np.eye(2 * n + 3)
    T[n + 2:2 * n + 2, :n] = np.eye(n)
    T[n + 2:2 * n + 2, n + 2:2 * n + 2] = -np.eye(n)
    return T

