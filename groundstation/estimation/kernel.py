"""ForceEstimator's compiled step: predict, pose update and accelerometer update in numba.

The same equations as model.propagate, accel.measure and filterpy's unscented transform (StockUKF
runs those; the equivalence tests and `python -m bench.ukf` hold the two together to 1e-9), written
point by point in loops that numba compiles to machine code: at 18 states and 37 sigma points the
numpy version was bound by the cost of its ~60 calls a step, not by its arithmetic.

Arrays in, arrays out, nothing kept between calls: the filter's state stays in ErrorStateUKF.
`params` packs ModelParams (`pack_params`): mass kg, inertia FRD kg·m² (3), rate-loop T2 FRD s
(3), own drag NED N·s/m (3). Frames: position, velocity and force world NED; rates, attitude
error and torque body FRD; the thrust is mass-normalized (m/s² along −body z). A call returns
ok = False where LAPACK's dpotrf would fail (a covariance not positive definite), with its other
outputs undefined.

The public steps carry their signatures (float64 arrays, C-contiguous but for the commanded rates):
numba compiles them when this module is imported, never inside a control tick, and refuses other
types with a TypeError rather than compiling again. Compiled once per source version into numba's
cache (`__pycache__` beside this file, or the user's cache where that is read-only): a process
loads it in ~0.2 s; the first import after a change compiles it (~10 s; `make`'s install step
does that once).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from groundstation import frames, jitcache
from groundstation.estimation import model
from groundstation.frames import GRAVITY_M_S2

jitcache.forget_if_changed(__file__, (frames.__file__, model.__file__))  # the float helpers compiled in below

N = 18
N_POINTS = 2 * N + 1
_JIT = dict(cache=True, error_model="numpy")  # numpy's: x/0 is inf or NaN, no check per division


def pack_params(params) -> np.ndarray:
    """ModelParams as the (10,) float array the kernels take."""
    return np.concatenate(([params.mass_kg], params.inertia_kg_m2, params.rate_time_constant_s,
                           params.drag_ns_per_m)).astype(float)


# ---- the float helpers the lean Python code already has, compiled -------------------------------
_qmul = njit(**_JIT)(frames.quat_mul_f)  # (w, x, y, z) tuples
_qexp = njit(**_JIT)(frames.quat_exp_f)
_qnormalize = njit(**_JIT)(frames.quat_normalize_f)
_qlog = njit(**_JIT)(frames.quat_log_f)
_lag = njit(**_JIT)(model.lag_factors)
_drag_step = njit(**_JIT)(model.drag_step)
_fold = njit(**_JIT)(model.fold_attitude_f)
_attitude_error = njit(**_JIT)(model.attitude_error_f)


# ---- the process model ---------------------------------------------------------------------
@njit(**_JIT)
def _rate_terms(dt, params):
    """Per body axis: the rate loop's decay over dt and interval-mean gain (model.lag_factors),
    and T2/I (the torque's share of the steady rate)."""
    decay, gain, torque_to_rate = np.empty(3), np.empty(3), np.empty(3)
    for a in range(3):
        t2 = params[4 + a]
        decay[a], gain[a] = _lag(dt, t2)
        torque_to_rate[a] = t2 / params[1 + a]
    return decay, gain, torque_to_rate


@njit(**_JIT)
def _drag_terms(dt, params):
    """model.drag_factors: (decay, φ1, φ2) per world axis."""
    decay, phi1, phi2 = np.empty(3), np.empty(3), np.empty(3)
    for a in range(3):
        decay[a], phi1[a], phi2[a] = _drag_step(dt, params[7 + a], params[0])
    return decay, phi1, phi2


@njit(**_JIT)
def _reference_after(x, q_ref, dt, cmd, params, rate_terms):
    """model.reference_after: q_ref turned by the state x's interval-mean rate."""
    _, gain, torque_to_rate = rate_terms
    v = np.empty(3)
    for a in range(3):
        steady = cmd[a] + torque_to_rate[a] * x[15 + a]
        v[a] = (steady + (x[6 + a] - steady) * gain[a]) * dt
    return _qnormalize(_qmul((q_ref[0], q_ref[1], q_ref[2], q_ref[3]), _qexp(v[0], v[1], v[2])))


@njit(**_JIT)
def _propagate_point(x, out, q_ref, q_next_ref, dt, thrust, cmd, params, rate_terms, drag_terms):
    """model.propagate for one state x (18,) into out (18,), δθ' about q_next_ref."""
    decay, gain, torque_to_rate = rate_terms
    v_decay, phi1, phi2 = drag_terms
    half = 0.5 * dt
    for a in range(3):
        steady = cmd[a] + torque_to_rate[a] * x[15 + a]
        offset = x[6 + a] - steady
        out[6 + a] = steady + offset * decay[a]
        out[9 + a] = (steady + offset * gain[a]) * half  # ω̄ dt/2 until δθ' is written (no allocation)
    half_turn = _qexp(out[9], out[10], out[11])
    q_mid = _qmul(_qmul((q_ref[0], q_ref[1], q_ref[2], q_ref[3]), _qexp(x[9], x[10], x[11])), half_turn)
    q_new = _qmul(q_mid, half_turn)
    mw, mx, my, mz = q_mid
    body_z = (2 * (mx * mz + mw * my), 2 * (my * mz - mw * mx), 1 - 2 * (mx * mx + my * my))
    mass = params[0]
    for a in range(3):
        accel = (GRAVITY_M_S2 if a == 2 else 0.0) - thrust * body_z[a] + x[12 + a] / mass
        out[a] = x[a] + x[3 + a] * phi1[a] + phi2[a] * accel
        out[3 + a] = x[3 + a] * v_decay[a] + phi1[a] * accel
    rw, rx, ry, rz = q_next_ref
    out[9], out[10], out[11] = _qlog(_qmul((rw, -rx, -ry, -rz), q_new))
    for i in range(12, 18):
        out[i] = x[i]


# ---- linear algebra on 18x18 (a loop beats a LAPACK call's overhead at this size) -------------
@njit(**_JIT)
def _cholesky_lower(A, n):
    """L with L Lᵀ = A[:n, :n], reading the lower triangle; ok False where dpotrf fails."""
    L = np.zeros((n, n))
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:  # NaN too
            return L, False
        d = math.sqrt(d)
        L[j, j] = d
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / d
    return L, True


@njit("(f8[::1], f8[:, ::1], f8)", **_JIT)
def sigma_points(x, P, scale):
    """filterpy's Merwe points, one a row: x, x + Uᵢ, x − Uᵢ with Uᵀ U = scale·P (U = Lᵀ)."""
    L, ok = _cholesky_lower(scale * P, N)
    chi = np.empty((N_POINTS, N))
    chi[0] = x
    for i in range(N):
        for k in range(N):
            chi[1 + i, k] = x[k] + L[k, i]
            chi[1 + N + i, k] = x[k] - L[k, i]
    return chi, ok


@njit(**_JIT)
def _correct(x, P, S, pxz_t, innovation, m):
    """(x + K ν, P − K S Kᵀ, NIS) for K = P_xz S⁻¹, from S (m, m) and P_xzᵀ (m, 18): with
    S = L Lᵀ, W = L⁻¹ P_xzᵀ and u = L⁻¹ ν, K ν = Wᵀ u, K S Kᵀ = Wᵀ W, NIS = uᵀ u."""
    L, ok = _cholesky_lower(S, m)
    W = pxz_t.copy()
    u = innovation.copy()
    for i in range(m):  # forward substitution, all columns at once
        for k in range(i):
            lik = L[i, k]
            for j in range(N):
                W[i, j] -= lik * W[k, j]
            u[i] -= lik * u[k]
        d = L[i, i]
        for j in range(N):
            W[i, j] /= d
        u[i] /= d
    x_new = x.copy()
    P_new = np.empty((N, N))
    nis = 0.0
    for i in range(m):
        nis += u[i] * u[i]
    for j in range(N):
        s = 0.0
        for i in range(m):
            s += W[i, j] * u[i]
        x_new[j] += s
        for k in range(j, N):
            s = 0.0
            for i in range(m):
                s += W[i, j] * W[i, k]
            P_new[j, k] = P_new[k, j] = P[j, k] - s
    return x_new, P_new, nis, ok


# ---- the three steps ----------------------------------------------------------------------
@njit("(f8[:, ::1], f8[::1], f8, f8, f8[:], f8[::1])", **_JIT)
def propagate_points(chi, q_ref, dt, thrust, cmd, params):
    """(the points chi (n, 18), one a row, dt on; q_ref_next): model.propagate of each point
    about reference_after's q_ref_next, from the first point (the mean)."""
    rate_terms = _rate_terms(dt, params)
    drag_terms = _drag_terms(dt, params)
    q_next = np.array(_reference_after(chi[0], q_ref, dt, cmd, params, rate_terms))
    moved = np.empty_like(chi)
    for p in range(chi.shape[0]):
        _propagate_point(chi[p], moved[p], q_ref, q_next, dt, thrust, cmd, params, rate_terms, drag_terms)
    return moved, q_next


@njit("(f8[::1], f8[:, ::1], f8[::1], f8, f8, f8[:], f8[::1], f8[:, :, ::1], f8[::1], f8[::1], f8)", **_JIT)
def predict(x, P, q_ref, dt, thrust, cmd, params, q_terms, wm, wc, scale):
    """(x, P, q_ref_next, ok) dt on: the sigma points of (x, P) through the process model
    (propagate_points), their weighted mean and covariance (filterpy's unscented_transform),
    plus Q = q_terms[0]·dt + q_terms[1]·dt² + q_terms[2]·dt³ (model.process_noise_terms)."""
    chi, ok = sigma_points(x, P, scale)
    x_new = np.zeros(N)
    P_new = np.empty((N, N))
    if not ok:
        return x_new, P_new, q_ref.copy(), False
    moved, q_next = propagate_points(chi, q_ref, dt, thrust, cmd, params)
    for p in range(N_POINTS):
        for k in range(N):
            x_new[k] += wm[p] * moved[p, k]
    for p in range(N_POINTS):
        for k in range(N):
            moved[p, k] -= x_new[k]
    dt2, dt3 = dt * dt, dt * dt * dt
    for j in range(N):
        for k in range(j, N):
            P_new[j, k] = q_terms[0, j, k] * dt + q_terms[1, j, k] * dt2 + q_terms[2, j, k] * dt3
    for p in range(N_POINTS):
        for j in range(N):
            a = wc[p] * moved[p, j]
            for k in range(j, N):
                P_new[j, k] += a * moved[p, k]
    for j in range(N):
        for k in range(j + 1, N):
            P_new[k, j] = P_new[j, k]
    return x_new, P_new, q_next, True


@njit("(f8[::1], f8[::1], f8, f8, f8[:], f8[::1])", **_JIT)
def look_ahead(x, q_ref, dt, thrust, cmd, params):
    """(x, q) dt on for the mean alone: propagate about reference_after's q_ref_next, and the
    attitude q_ref_next ⊗ exp(δθ') (normalized; q_ref_next itself where δθ' is zero)."""
    rate_terms = _rate_terms(dt, params)
    q_next = np.array(_reference_after(x, q_ref, dt, cmd, params, rate_terms))
    out = np.empty(N)
    _propagate_point(x, out, q_ref, q_next, dt, thrust, cmd, params, rate_terms, _drag_terms(dt, params))
    if out[9] == 0.0 and out[10] == 0.0 and out[11] == 0.0:
        return out, q_next
    q = _qmul((q_next[0], q_next[1], q_next[2], q_next[3]), _qexp(out[9], out[10], out[11]))
    return out, np.array(_qnormalize(q))


@njit("(f8[::1], f8[:, ::1], f8[::1], f8[:, ::1])", **_JIT)
def update_pose(x, P, z, R):
    """(x, P, innovation, NIS, ok) after a pose z = [position NED, δθ FRD] = x[0:3, 9:12] + v,
    v ~ (0, R): h is linear and the sigma points reproduce (x, P) exactly, so the unscented
    update is the Kalman update (S = P[M, M] + R, P_xz = P[:, M])."""
    m = 6
    idx = (0, 1, 2, 9, 10, 11)
    S = np.empty((m, m))
    pxz_t = np.empty((m, N))
    innovation = np.empty(m)
    for i in range(m):
        innovation[i] = z[i] - x[idx[i]]
        for j in range(m):
            S[i, j] = P[idx[i], idx[j]] + R[i, j]
        for k in range(N):
            pxz_t[i, k] = P[idx[i], k]
    x_new, P_new, nis, ok = _correct(x, P, S, pxz_t, innovation, m)
    return x_new, P_new, innovation, nis, ok


@njit("(f8[::1], f8[:, ::1], f8[::1], f8[::1], f8[::1], f8[:, ::1])", **_JIT)
def update_pose_reset(x, P, q_ref, position, q, R):
    """(x, P, q_ref, innovation, NIS, ok) after fusing a pose (position NED m, attitude q FRD→NED)
    and the reset that follows it: z = [position, model.attitude_error_f(q_ref, q)] through
    update_pose, then the corrected δθ folded into q_ref (model.fold_attitude) and zeroed."""
    z = np.empty(6)
    z[0], z[1], z[2] = position[0], position[1], position[2]
    z[3], z[4], z[5] = _attitude_error(q_ref[0], q_ref[1], q_ref[2], q_ref[3], q[0], q[1], q[2], q[3])
    x_new, P_new, innovation, nis, ok = update_pose(x, P, z, R)
    if not ok:
        return x, P, q_ref, innovation, nis, False
    q_new = np.array(_fold(q_ref[0], q_ref[1], q_ref[2], q_ref[3], x_new[9], x_new[10], x_new[11]))
    x_new[9] = x_new[10] = x_new[11] = 0.0
    return x_new, P_new, q_new, innovation, nis, True


@njit("(f8[::1], f8[:, ::1], f8[::1], f8[::1])", **_JIT)
def health(x, P, q_ref, max_variance):
    """(healthy, force 1-σ (3,) N) of ErrorStateUKF.state: every variance > 0 and below its bound,
    x, q_ref and P finite (a NaN fails every comparison); the force's σ from P's diagonal."""
    healthy = True
    for i in range(N):
        d = P[i, i]
        if not (d > 0.0 and d < max_variance[i]) or not math.isfinite(x[i]):
            healthy = False
        for j in range(N):
            if not math.isfinite(P[i, j]):
                healthy = False
    for i in range(4):
        if not math.isfinite(q_ref[i]):
            healthy = False
    sigma = np.empty(3)
    for a in range(3):
        d = P[12 + a, 12 + a]
        sigma[a] = 0.0 if d < 0.0 else math.sqrt(d)  # Python's max(d, 0.0): a NaN stays NaN
    return healthy, sigma


@njit("(f8[:, ::1], f8[::1], f8, f8[::1])", **_JIT)
def accel_points(chi, q_ref, thrust, params):
    """accel.measure of each point of chi (n, 18), one a row: h (n, 3), body FRD m/s²,
    h = Rᵀ(q_ref ⊗ exp(δθ)) (f − D v)/m − thrust e3."""
    h = np.empty((chi.shape[0], 3))
    mass = params[0]
    for p in range(chi.shape[0]):
        w, qx, qy, qz = _qmul((q_ref[0], q_ref[1], q_ref[2], q_ref[3]), _qexp(chi[p, 9], chi[p, 10], chi[p, 11]))
        a0 = (chi[p, 12] - params[7] * chi[p, 3]) / mass
        a1 = (chi[p, 13] - params[8] * chi[p, 4]) / mass
        a2 = (chi[p, 14] - params[9] * chi[p, 5]) / mass
        # Rᵀ(q) a, R as frames.quat_to_rotmat
        h[p, 0] = (1 - 2 * (qy * qy + qz * qz)) * a0 + 2 * (qx * qy + w * qz) * a1 + 2 * (qx * qz - w * qy) * a2
        h[p, 1] = 2 * (qx * qy - w * qz) * a0 + (1 - 2 * (qx * qx + qz * qz)) * a1 + 2 * (qy * qz + w * qx) * a2
        h[p, 2] = (2 * (qx * qz + w * qy) * a0 + 2 * (qy * qz - w * qx) * a1 + (1 - 2 * (qx * qx + qy * qy)) * a2
                   - thrust)
    return h


@njit("(f8[::1], f8[:, ::1], f8[::1], f8[::1], f8, f8[::1], f8[:, ::1], f8[::1], f8[::1], f8)", **_JIT)
def update_imu(x, P, q_ref, z, thrust, params, R, wm, wc, scale):
    """(x, P, innovation, NIS, ok) after an accelerometer sample z (body FRD m/s², noise R):
    filterpy's unscented update with h = accel_points, through the sigma points of (x, P)."""
    chi, ok = sigma_points(x, P, scale)
    if not ok:
        return x, P, np.zeros(3), 0.0, False
    h = accel_points(chi, q_ref, thrust, params)
    z_pred = np.zeros(3)
    for p in range(N_POINTS):
        for b in range(3):
            z_pred[b] += wm[p] * h[p, b]
    S = R.copy()
    pxz_t = np.zeros((3, N))
    for p in range(N_POINTS):
        for b in range(3):
            db = h[p, b] - z_pred[b]
            for c in range(3):
                S[b, c] += wc[p] * db * (h[p, c] - z_pred[c])
            for k in range(N):
                pxz_t[b, k] += wc[p] * db * (chi[p, k] - x[k])
    innovation = z - z_pred
    x_new, P_new, nis, ok = _correct(x, P, S, pxz_t, innovation, 3)
    return x_new, P_new, innovation, nis, ok
