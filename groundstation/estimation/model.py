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
    """(e^(−dt/τ), (1 − e^(−dt/τ))·τ/dt): a first-order lag's decay over dt and its interval-mean gain."""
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
    decay, phi1, phi2 = [], [], []
    for drag in drag_ns_per_m.tolist():
        x = drag / mass_kg * dt_s
        if x < 1e-3:  # the series: (x + expm1(−x))/x² loses 2ε/x to cancellation (exact at x = 0)
            g1 = 1.0 - x / 2.0 + x * x / 6.0 - x * x * x / 24.0
            g2 = 0.5 - x / 6.0 + x * x / 24.0 - x * x * x / 120.0
        else:
            em = math.expm1(-x)
            g1, g2 = -em / x, (x + em) / (x * x)
        decay.append(math.exp(-x))
        phi1.append(g1 * dt_s)
        phi2.append(g2 * dt_s * dt_s)
    return tuple(decay), tuple(phi1), tuple(phi2)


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


# ---- the lean versions: ForceEstimator's hot path ---------------------------------------------
# The same equations as above, for the two shapes the estimator runs every tick: one state (the
# mean, in plain floats: numpy costs ~1 µs per call on a 3-vector, a float operation ~30 ns) and
# all 2n+1 sigma points (as few numpy calls as possible). StockUKF runs the generic versions above,
# so the equivalence tests check these against them.

def fold_attitude(q_ref, dtheta) -> np.ndarray:
    """frames.quat_normalize(q_ref ⊗ exp(δθ)) for one attitude, in floats (frames.quat_exp_f,
    quat_mul_f and quat_normalize_f written out: this runs on every update)."""
    w, x, y, z = q_ref.tolist()
    vx, vy, vz = dtheta.tolist()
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
    return np.array((qw / n, qx / n, qy / n, qz / n))


def attitude_error(q_ref, q) -> list:
    """frames.quat_log(q_ref* ⊗ q) for one attitude, in floats."""
    rw, rx, ry, rz = q_ref.tolist()
    qw, qx, qy, qz = np.asarray(q, float).tolist()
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
    return [x * scale, y * scale, z * scale]


class MeanModel:
    """reference_after and propagate for the one mean state, in plain floats: the look-ahead
    that predicted() runs every control tick."""

    def __init__(self, params: ModelParams):
        self._params = params
        self._t2 = tuple(params.rate_time_constant_s.tolist())
        self._inertia = tuple(params.inertia_kg_m2.tolist())
        self._mass = params.mass_kg

    def _rates(self, xs, cmd, dt_s):
        """(rates at dt, interval-mean rates) as rate_response, for x as a list."""
        decays, gains = rate_lag_factors(dt_s, self._params.rate_time_constant_s)
        nxt, mean = [], []
        for r, tq, c, inertia, t2, decay, gain in zip(xs[6:9], xs[15:18], cmd, self._inertia, self._t2,
                                                      decays, gains):
            steady = c + t2 * tq / inertia
            offset = r - steady
            nxt.append(steady + offset * decay)
            mean.append(steady + offset * gain)
        return nxt, mean

    def look_ahead(self, x, q_ref, dt_s, thrust_mean_m_s2, rates_cmd) -> tuple[np.ndarray, np.ndarray]:
        """(x, attitude) after dt_s: propagate about reference_after's q_ref_next, then the
        attitude q_ref_next ⊗ exp(δθ) as the filter's snapshot has it."""
        xs = x.tolist()
        rates_next, (wx, wy, wz) = self._rates(xs, rates_cmd.tolist(), dt_s)
        qr = q_ref.tolist()
        q_ref_next = frames.quat_normalize_f(frames.quat_mul_f(qr, frames.quat_exp_f(wx * dt_s, wy * dt_s, wz * dt_s)))
        h = 0.5 * dt_s
        half_turn = frames.quat_exp_f(wx * h, wy * h, wz * h)
        q_mid = frames.quat_mul_f(frames.quat_mul_f(qr, frames.quat_exp_f(*xs[9:12])), half_turn)
        q_next = frames.quat_mul_f(q_mid, half_turn)
        w, qx, qy, qz = q_mid
        body_z = (2 * (qx * qz + w * qy), 2 * (qy * qz - w * qx), 1 - 2 * (qx * qx + qy * qy))
        decay, phi1, phi2 = drag_factors(dt_s, self._params.drag_ns_per_m, self._mass)
        pos, vel = [], []
        for axis, gravity in ((0, 0.0), (1, 0.0), (2, frames.GRAVITY_M_S2)):
            accel = gravity - thrust_mean_m_s2 * body_z[axis] + xs[12 + axis] / self._mass
            pos.append(xs[axis] + xs[3 + axis] * phi1[axis] + phi2[axis] * accel)
            vel.append(xs[3 + axis] * decay[axis] + phi1[axis] * accel)
        rw, rx, ry, rz = q_ref_next
        att = frames.quat_log_f(frames.quat_mul_f((rw, -rx, -ry, -rz), q_next))
        q = frames.quat_normalize_f(frames.quat_mul_f(q_ref_next, frames.quat_exp_f(*att))) if any(att) else q_ref_next
        return np.array(pos + vel + rates_next + list(att) + xs[12:18]), np.array(q)


def _product_tensor() -> np.ndarray:
    """C (4, 4, 4): (a ⊗ b)_k = Σ_ij a_i b_j C[i, j, k], the Hamilton product's coefficients."""
    c = np.zeros((4, 4, 4))
    for i, j, k, sign in ((0, 0, 0, 1), (1, 1, 0, -1), (2, 2, 0, -1), (3, 3, 0, -1),
                          (0, 1, 1, 1), (1, 0, 1, 1), (2, 3, 1, 1), (3, 2, 1, -1),
                          (0, 2, 2, 1), (1, 3, 2, -1), (2, 0, 2, 1), (3, 1, 2, 1),
                          (0, 3, 3, 1), (1, 2, 3, 1), (2, 1, 3, -1), (3, 0, 3, 1)):
        c[i, j, k] = sign
    return c


_C = _product_tensor()
# (a ⊗ e ⊗ h)_k = Σ_mlj a_m e_l h_j _TRIPLE[m, k, l, j]
_TRIPLE = np.einsum("mli,ijk->mklj", _C, _C)
# body_z_ned(q) − e3 = _BODY_Z @ (q[_BZ_A] · q[_BZ_B]): 2(xz + wy), 2(yz − wx), −2(x² + y²)
_BZ_A, _BZ_B = (1, 0, 2, 0, 1, 2), (3, 2, 3, 1, 1, 2)
_BODY_Z = np.array([[2.0, 2.0, 0.0, 0.0, 0.0, 0.0],
                    [0.0, 0.0, 2.0, -2.0, 0.0, 0.0],
                    [0.0, 0.0, 0.0, 0.0, -2.0, -2.0]])
_TINY = 1e-300  # a floor for divisors that are zero only where their numerator is zero too
_EXP_FLOOR = 1e-150  # its square is the smallest |u|² exp sees (still a normal float)


def _chain_tensor() -> np.ndarray:
    """(16, 19 · 32): with a = [−thrust·q_ref, q_ref, A/2, A] (A = q_ref_next* ⊗ q_ref) and the
    outer products O[l·8 + j·2 + s] = e_l H_s,j (e = exp(δθ), H_0 = exp(ω̄dt/2), H_1 = exp(ω̄dt)),
    (a @ this).reshape(19, 32) @ O gives, per point, rows
      0-5: −thrust·q_mid[_BZ_A], 6-11: q_mid[_BZ_B], 12-15: q_rel/2, 16-18: q_rel[1:]
    where q_mid = q_ref ⊗ e ⊗ H_0 and q_rel = A ⊗ e ⊗ H_1 = q_ref_next* ⊗ q_next."""
    rows = ([(0, 0, k) for k in _BZ_A] + [(1, 0, k) for k in _BZ_B]
            + [(2, 1, k) for k in range(4)] + [(3, 1, k) for k in range(1, 4)])
    out = np.zeros((4, 4, len(rows), 4, 4, 2))  # [block, m, row, l, j, s]
    for r, (block, s, k) in enumerate(rows):
        out[block, :, r, :, :, s] = _TRIPLE[:, k]
    return out.reshape(16, len(rows) * 32)


_CHAIN = _chain_tensor()


class DtCache:
    """What depends on dt only, kept for the last few distinct dt. Mocap capture times jitter in
    their last bits (k·h − (k − 10)·h takes a handful of float values), so a few entries hit on
    nearly every step, with the exact dt: a hit gives the very matrices a rebuild would."""

    def __init__(self, build, size: int = 16):
        self._build = build
        self._size = size
        self._entries: dict[float, object] = {}

    def __call__(self, dt_s: float):
        entry = self._entries.get(dt_s)
        if entry is None:
            if len(self._entries) >= self._size:
                del self._entries[next(iter(self._entries))]  # the oldest
            entry = self._entries[dt_s] = self._build(dt_s)
        return entry


class SigmaPropagator:
    """propagate() for all sigma points at once, regrouped for the fewest numpy calls (~25).

    Points are columns here (18, n), so every elementwise call runs along n. The same equations
    as propagate(), in three batched steps:
    - everything linear in the state (position and velocity, with the vehicle's own drag, but for
      the thrust; the rate lag per axis, force, torque, and each point's half rotation vectors δθ/2,
      ω̄dt/4 and ω̄dt/2) is one matmul
      of the sigma points, augmented with a row of ones, by a matrix that depends on dt only
      (cached) but for its constant column (gravity, thrust along e3, commanded rates);
    - exp of the three rotation vectors in one go;
    - the attitude chain q_mid = q_ref ⊗ exp(δθ) ⊗ exp(ω̄dt/2), q_next = q_mid ⊗ exp(ω̄dt/2),
      δθ' = log(q_ref_next* ⊗ q_next), and the six products of q_mid the thrust direction
      body_z_ned(q_mid) needs, are one matmul of the outer products of the exps (see
      _chain_tensor; exp(ω̄dt/2)² = exp(ω̄dt): rotations about one axis add).
    So it gives propagate()'s numbers to round-off (checked against StockUKF, which runs propagate).
    """

    def __init__(self, params: ModelParams, n_points: int):
        self._n = n_points
        self._aug = np.ones((N_STATE + 1, n_points))  # [sigma points; 1]
        self._quats = np.empty((4, 3, n_points))  # [component, vector, point]
        self.set_params(params)

    def set_params(self, params: ModelParams) -> None:
        """New model parameters (drag, rate-loop T2 identified in flight): the dt terms are rebuilt."""
        self._params = params
        self._terms = DtCache(self._dt_terms)

    @property
    def sigmas(self) -> np.ndarray:
        """The (18, n) buffer, one sigma point a column, the caller fills before propagate."""
        return self._aug[:N_STATE]

    def _dt_terms(self, dt_s: float):
        p = self._params
        decay, gain = rate_lag_factors(dt_s, p.rate_time_constant_s)
        torque_to_rate = (p.rate_time_constant_s / p.inertia_kg_m2).tolist()
        v_decay, phi1, phi2 = drag_factors(dt_s, p.drag_ns_per_m, p.mass_kg)
        # → [state; half rotation vectors, component-major: (δθ/2, ω̄dt/4, ω̄dt/2)_x, (…)_y, (…)_z,
        # and a 4th component _EXP_FLOOR], stored transposed so that the constant column, set
        # every step, is one contiguous row
        linear_t = np.zeros((N_STATE + 1, N_STATE + 12))
        w = linear_t.T  # row: output, column: input state
        for a in range(3):
            w[a, a] = w[12 + a, 12 + a] = w[15 + a, 15 + a] = 1.0
            # p' = p + φ1 v + φ2 a, v' = decay v + φ1 a (drag_factors), a ∋ f/m
            w[a, 3 + a] = phi1[a]
            w[3 + a, 3 + a] = v_decay[a]
            w[a, 12 + a] = phi2[a] / p.mass_kg
            w[3 + a, 12 + a] = phi1[a] / p.mass_kg
            # ω' = ω_ss + (ω − ω_ss)·decay, ω̄ = ω_ss + (ω − ω_ss)·gain, ω_ss = ω_cmd + T2 I⁻¹τ
            w[6 + a, 6 + a] = decay[a]
            w[6 + a, 15 + a] = (1.0 - decay[a]) * torque_to_rate[a]
            w[N_STATE + 3 * a, 9 + a] = 0.5
            for row, turn in ((N_STATE + 3 * a + 1, 0.25 * dt_s), (N_STATE + 3 * a + 2, 0.5 * dt_s)):
                w[row, 6 + a] = turn * gain[a]
                w[row, 15 + a] = turn * (1.0 - gain[a]) * torque_to_rate[a]
        # per axis: the commanded rate's share of ω', ω̄dt/4 and ω̄dt/2
        input_gains = tuple((1.0 - d, 0.25 * dt_s * (1.0 - g), 0.5 * dt_s * (1.0 - g)) for d, g in zip(decay, gain))
        thrust_gains = np.vstack((np.array(phi2)[:, None] * _BODY_Z, np.array(phi1)[:, None] * _BODY_Z))
        return linear_t, input_gains, thrust_gains, (phi2[2], phi1[2])

    def propagate(self, dt_s, thrust_mean_m_s2, rates_cmd_frd_rad_s, q_ref) -> tuple[np.ndarray, np.ndarray]:
        """(the states (18, n) after dt_s of the sigma points in `sigmas`, a view of a buffer;
        q_ref_next). The first point must be the mean: q_ref_next is reference_after's, from its
        interval-mean turn (the exp of its ω̄dt is among the exps here anyway)."""
        linear_t, ((rx, qx, fx), (ry, qy, fy), (rz, qz, fz)), thrust_gains, (pos_z, vel_z) = self._terms(dt_s)
        n = self._n
        cx, cy, cz = rates_cmd_frd_rad_s.tolist()
        gravity = frames.GRAVITY_M_S2 - thrust_mean_m_s2  # with the e3 part of −thrust·body_z
        fl = _EXP_FLOOR
        linear_t[N_STATE] = (0.0, 0.0, pos_z * gravity, 0.0, 0.0, vel_z * gravity,
                             rx * cx, ry * cy, rz * cz, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                             0.0, qx * cx, fx * cx, 0.0, qy * cy, fy * cy, 0.0, qz * cz, fz * cz, fl, fl, fl)
        y = linear_t.T @ self._aug
        out = y[:N_STATE]
        halves = y[N_STATE:].reshape(4, 3, n)  # [component, vector, point]
        # exp(2u) = (cos |u|, u sin|u|/|u|) for the three half vectors u of every point; the 4th
        # component _EXP_FLOOR keeps |u| > 0 and changes it only where |u| < 1e-142 (sin|u|/|u|
        # is then 1 either way)
        quats = self._quats
        angle = np.sqrt((halves * halves).sum(axis=0))
        np.cos(angle, out=quats[0])
        scale = np.sin(angle)
        scale /= angle
        np.multiply(halves[:3], scale, out=quats[1:])
        # the attitude chain, one matmul of the outer products e_l H_s,j (see _chain_tensor)
        qr = q_ref.tolist()
        q_ref_next = frames.quat_normalize_f(frames.quat_mul_f(qr, quats[:, 2, 0].tolist()))
        rw, rx, ry, rz = q_ref_next
        a = frames.quat_mul_f((rw, -rx, -ry, -rz), qr)
        t = -thrust_mean_m_s2
        left = np.array((t * qr[0], t * qr[1], t * qr[2], t * qr[3], *qr,
                         0.5 * a[0], 0.5 * a[1], 0.5 * a[2], 0.5 * a[3], *a)) @ _CHAIN
        outer = quats[:, None, :1] * quats[None, :, 1:]  # [l, j, s, point]
        chain = left.reshape(19, 32) @ outer.reshape(32, n)
        # the thrust along body z at mid-interval, but for its e3 part (in the constant column)
        out[:6] += thrust_gains @ (chain[0:6] * chain[6:12])
        # log: 2 atan(|v|/w) v/|v| (a negative w gives the w ≥ 0 hemisphere's rotation vector)
        w_half, v_half = chain[12], chain[13:16]
        s_half = np.sqrt((v_half * v_half).sum(axis=0))
        ratio = np.arctan(s_half / w_half)
        ratio /= np.maximum(s_half, _TINY)  # = 2/w to round-off below 1e-8
        np.multiply(chain[16:19], ratio, out=out[ATT])
        return out, np.array(q_ref_next)
