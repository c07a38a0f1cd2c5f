"""One mocap frame's predict + pose update for a whole fleet's estimators: a leading vehicle axis.

A fleet's estimators are V separate `ForceEstimator`s, each ~25 numpy calls per step on arrays of
18 x 37: the cost is the calls, not the arithmetic. `FleetEstimator.prefuse` runs the same maths as
each one's `predict(t, thrust, rates)` followed by `update(pose)` for all of them in the same ~40
calls on arrays with a vehicle axis in front (every vehicle its own dt, model parameters and
noises), and stages each result in its estimator (`ForceEstimator.stage`): the loop's own predict
and update calls with those very inputs then take it instead of computing. Staging is only a
cache: the loop's calls do not change, and a call with other inputs, or after the state changed,
computes as before. The numbers are the per-vehicle ones to round-off (~1e-14 relative over a
flight, tests/estimation/test_batch.py), so still equal to StockUKF (bench/ukf.py).

What stays per vehicle, in floats: the first-order thrust lag, the attitude reference's turn and the
reset after the update (a few µs each); the rest is batched: the dt terms (which the single filter
caches per dt), the process noise, the sigma points, their propagation (model.SigmaPropagator's regrouping), the unscented moments, and
the closed-form Kalman update of the linear pose measurement.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from groundstation import frames
from groundstation.estimation import model
from groundstation.estimation.base import TIME_TOLERANCE_S
from groundstation.estimation.layout import ATT, MEASURED, N_STATE
from groundstation.estimation.state import UpdateResult

N_POINTS = 2 * N_STATE + 1
_M = MEASURED
_AXES = np.arange(3)
_RATE, _ATT_I, _POS, _VEL = 6 + _AXES, 9 + _AXES, _AXES, 3 + _AXES


@dataclass(frozen=True, slots=True)
class Staged:
    """What predict(t_s, thrust, rates) then update(pose) give, computed ahead for one estimator."""

    version: int  # the estimator's state version it was computed from
    inputs: tuple  # (t_s, thrust_m_s2, (p, q, r))
    pose: object
    predicted: tuple  # (x, P, q_ref, thrust_eff, thrust_mean)
    updated: tuple  # (x, P, q_ref)
    result: UpdateResult


def _w_layout() -> tuple[np.ndarray, np.ndarray]:
    """The constant entries of W (30, 19) and the flat indices of the per-vehicle ones, in the
    order _linear_terms lists their values (rows: outputs, columns: [state, 1])."""
    w0 = np.zeros((N_STATE + 12, N_STATE + 1))
    w0[_POS, _POS] = w0[12 + _AXES, 12 + _AXES] = w0[15 + _AXES, 15 + _AXES] = 1.0
    half = N_STATE + 3 * _AXES
    w0[half, _ATT_I] = 0.5
    w0[N_STATE + 9:, N_STATE] = model._EXP_FLOOR
    one = np.full(3, N_STATE)
    places = [(_POS, _VEL), (_VEL, _VEL), (_POS, 12 + _AXES), (_VEL, 12 + _AXES), (_RATE, _RATE),
              (_RATE, 15 + _AXES), (_RATE, one),
              (half + 1, _RATE), (half + 1, 15 + _AXES), (half + 1, one),
              (half + 2, _RATE), (half + 2, 15 + _AXES), (half + 2, one),
              (np.array([2, 5]), np.array([N_STATE, N_STATE]))]
    flat = np.concatenate([r * (N_STATE + 1) + c for r, c in places])
    return w0, flat


_W0, _W_FLAT = _w_layout()


def _linear_terms(dt, mass, inertia, t2, drag, thrust, rates_cmd):
    """SigmaPropagator._dt_terms and its constant column for V vehicles: W (V, 30, 19) with
    y = W @ [sigma points; 1], and the thrust gains (V, 6, 6)."""
    v = len(dt)
    dt3 = dt[:, None]
    decay = np.exp(-dt3 / t2)
    gain = -np.expm1(-dt3 / t2) * t2 / dt3
    ttr = t2 / inertia
    x = drag / mass[:, None] * dt3
    small = x < 1e-3
    safe = np.where(small, 1.0, x)
    em = np.expm1(-safe)
    g1 = np.where(small, 1.0 - x / 2.0 + x * x / 6.0 - x * x * x / 24.0, -em / safe)
    g2 = np.where(small, 0.5 - x / 6.0 + x * x / 24.0 - x * x * x / 120.0, (safe + em) / (safe * safe))
    v_decay, phi1, phi2 = np.exp(-x), g1 * dt3, g2 * dt3 * dt3
    quarter, half = 0.25 * dt3, 0.5 * dt3
    lag, torque_gain = 1.0 - decay, 1.0 - gain
    gravity = frames.GRAVITY_M_S2 - thrust
    values = np.concatenate((
        phi1, v_decay, phi2 / mass[:, None], phi1 / mass[:, None], decay, lag * ttr, lag * rates_cmd,
        quarter * gain, quarter * torque_gain * ttr, quarter * torque_gain * rates_cmd,
        half * gain, half * torque_gain * ttr, half * torque_gain * rates_cmd,
        (phi2[:, 2] * gravity)[:, None], (phi1[:, 2] * gravity)[:, None]), axis=1)
    w = np.tile(_W0, (v, 1, 1))
    w.reshape(v, -1)[:, _W_FLAT] = values
    thrust_gains = np.concatenate((phi2[:, :, None] * model._BODY_Z, phi1[:, :, None] * model._BODY_Z), axis=1)
    return w, thrust_gains


def _noise_layout() -> tuple[np.ndarray, np.ndarray]:
    """(rows, columns) of process_noise's nonzero entries, in the order _add_process_noise lists them."""
    pairs = []
    for lo, hi in ((_POS, _VEL), (_ATT_I, _RATE)):
        pairs += [(lo, lo), (lo, hi), (hi, lo), (hi, hi)]
    pairs += [(12 + _AXES, 12 + _AXES), (15 + _AXES, 15 + _AXES)]
    return np.concatenate([r for r, _ in pairs]), np.concatenate([c for _, c in pairs])


_Q_ROWS, _Q_COLS = _noise_layout()


def _add_process_noise(P, dt, sigmas):
    """P += process_noise(dt) per vehicle, its nonzero entries only: per axis the blocks
    [[s² dt³/3, s² dt²/2], [s² dt²/2, s² dt]] pairing position with velocity and attitude with
    rate, and s² dt on force and torque. `sigmas` (V, 4): the acceleration, angular acceleration,
    force and torque noise intensities."""
    s2 = sigmas * sigmas
    d = dt[:, None]
    blocks = []
    for s in (s2[:, 0:1], s2[:, 1:2]):
        cross = np.repeat(s * d * d / 2.0, 3, axis=1)
        blocks += [np.repeat(s * d * d * d / 3.0, 3, axis=1), cross, cross, np.repeat(s * d, 3, axis=1)]
    blocks += [np.repeat(s2[:, 2:3] * d, 3, axis=1), np.repeat(s2[:, 3:4] * d, 3, axis=1)]
    P[:, _Q_ROWS, _Q_COLS] += np.concatenate(blocks, axis=1)


def _quat_mul(a, b):
    """Hamilton products of (V, 4) quaternions, row by row."""
    aw, ax, ay, az = a.T
    bw, bx, by, bz = b.T
    return np.stack((aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw), axis=1)


def _hemisphere_normalize(q):
    """frames.quat_normalize for (V, 4): unit norm, w >= 0."""
    n = np.sqrt((q * q).sum(axis=1))
    return q / np.where(q[:, 0] < 0.0, -n, n)[:, None]


def _attitude_error(q_ref, q):
    """model.attitude_error for (V, 4): log(q_ref* ⊗ q), (V, 3)."""
    conj = q_ref * np.array((1.0, -1.0, -1.0, -1.0))
    d = _quat_mul(conj, q)
    d = np.where(d[:, :1] < 0.0, -d, d)
    v = d[:, 1:]
    s = np.sqrt((v * v).sum(axis=1))
    tiny = s < 1e-8
    scale = np.where(tiny, 2.0 / d[:, 0], 2.0 * np.arctan2(s, d[:, 0]) / np.where(tiny, 1.0, s))
    return v * scale[:, None]


def _fold(q_ref, dtheta):
    """model.fold_attitude for (V, 4) and (V, 3): q_ref ⊗ exp(δθ), normalized, w >= 0."""
    angle = np.sqrt((dtheta * dtheta).sum(axis=1))
    half = 0.5 * angle
    tiny = angle < 1e-8
    scale = np.where(tiny, 0.5 - angle * angle / 48.0, np.sin(half) / np.where(tiny, 1.0, angle))
    e = np.concatenate((np.cos(half)[:, None], dtheta * scale[:, None]), axis=1)
    return _hemisphere_normalize(_quat_mul(q_ref, e))


def _sigma_config(estimator) -> tuple:
    c = estimator._cfg
    return c.sigma_alpha, c.sigma_beta, c.sigma_kappa


class FleetEstimator:
    """Batches the pose step of several ForceEstimators (see the module docstring)."""

    def __init__(self):
        self.staged = 0  # estimator steps staged so far
        self.fallbacks = 0  # jobs left to the estimator's own step (see batchable)

    @staticmethod
    def batchable(estimator, t_s: float) -> bool:
        """What the batch computes is what the estimator's own step would: initialized and healthy,
        the shipped (non-negative) sigma weights, and a real step forward in time."""
        return (getattr(estimator, "_sqrt_weights", False) and estimator.initialized and not estimator._failed
                and t_s - estimator.t_s > TIME_TOLERANCE_S)

    def prefuse(self, jobs) -> int:
        """jobs: [(estimator, t_s, thrust_m_s2, rates_cmd_frd_rad_s (3 floats), pose)]; stages each
        one's predict + update (returns how many). One weight set per batch: jobs whose sigma-point
        weights differ from the first's are left to their own step."""
        batch = [j for j in jobs if self.batchable(j[0], j[1])]
        if batch:
            sigma = _sigma_config(batch[0][0])
            batch = [j for j in batch if _sigma_config(j[0]) == sigma]
        self.fallbacks += len(jobs) - len(batch)
        if len(batch) < 2:  # one alone costs the same in its own step
            self.fallbacks += len(batch)
            return 0
        try:
            staged = self._run(batch)
        except np.linalg.LinAlgError:  # a covariance not positive definite: each filter says so itself
            self.fallbacks += len(batch)
            return 0
        self.staged += staged
        return staged

    def _run(self, batch) -> int:
        ests = [j[0] for j in batch]
        first = ests[0]
        v = len(batch)
        t_s = np.array([j[1] for j in batch])
        thrust_cmd = [float(j[2]) for j in batch]
        rates_cmd = np.array([[float(r) for r in j[3]] for j in batch])
        params = [e._params for e in ests]
        dt = t_s - np.array([e.t_s for e in ests])
        # the motor lag (floats, as the filter's own predict)
        lag = [model.first_order(e._thrust_eff_m_s2 if e._thrust_eff_m_s2 is not None else u, u, d,
                                 p.thrust_time_constant_s)
               for e, u, d, p in zip(ests, thrust_cmd, dt.tolist(), params)]
        thrust_mean = np.array([m for _, m in lag])
        x = np.array([e._x for e in ests])
        P = np.array([e._P for e in ests])
        q_ref = np.array([e._q_ref for e in ests])
        # sigma points: x, x ± the columns of L, L Lᵀ = (n + λ) P (as _draw_sigma_points' Uᵀ)
        L = np.linalg.cholesky(first._sigma_scale * P)
        aug = np.ones((v, N_STATE + 1, N_POINTS))
        aug[:, :N_STATE, 0] = x
        np.add(x[:, :, None], L, out=aug[:, :N_STATE, 1:N_STATE + 1])
        np.subtract(x[:, :, None], L, out=aug[:, :N_STATE, N_STATE + 1:])
        mass = np.array([p.mass_kg for p in params])
        w, thrust_gains = _linear_terms(dt, mass, np.array([p.inertia_kg_m2 for p in params]),
                                        np.array([p.rate_time_constant_s for p in params]),
                                        np.array([p.drag_ns_per_m for p in params]), thrust_mean, rates_cmd)
        sigmas_f, q_ref_next = self._propagate(w, thrust_gains, aug, q_ref, thrust_mean)
        # the unscented moments: [x | D] = χ [Wm | centred √Wc], P = D Dᵀ + Q (the filter's own
        # E Eᵀ has chol(Q) as E's last block: the same P to round-off)
        spread = (sigmas_f.reshape(v * N_STATE, N_POINTS) @ first._moments).reshape(v, N_STATE, 1 + N_POINTS)
        x_pred = spread[:, :, 0].copy()
        d = spread[:, :, 1:]
        P_pred = d @ d.transpose(0, 2, 1)
        cfgs = [e._cfg for e in ests]
        _add_process_noise(P_pred, dt, np.array([(c.accel_noise_m_s2, c.angular_accel_noise_rad_s2,
                                                  c.force_noise_n_per_sqrt_s, c.torque_noise_nm_per_sqrt_s)
                                                 for c in cfgs]))
        P_pred += P_pred.transpose(0, 2, 1)
        P_pred *= 0.5
        # the pose update in closed form (ForceEstimator._update_moments, _correct_with)
        z_pos = np.array([np.asarray(j[4].position_ned_m, float) for j in batch])
        z_att = _attitude_error(q_ref_next, np.array([np.asarray(j[4].q_frd_to_ned, float) for j in batch]))
        innovation = np.concatenate((z_pos, z_att), axis=1) - x_pred[:, _M]
        S = P_pred[:, _M[:, None], _M]
        r = np.array([(c.position_noise_m**2,) * 3 + (c.attitude_noise_rad**2,) * 3 for c in cfgs])
        S[:, np.arange(6), np.arange(6)] += r
        # K = P_xz S⁻¹ with P_xz = P[:, M]: x + K ν, P − K P_xzᵀ, NIS = νᵀ S⁻¹ ν (S is 6 x 6 and well
        # conditioned: its inverse costs less than a batched triangular solve)
        rhs = np.concatenate((P_pred[:, _M, :], innovation[:, :, None]), axis=2)
        gain = np.linalg.inv(S) @ rhs  # [S⁻¹ P_xzᵀ | S⁻¹ ν]
        pxz_t = rhs[:, :, :N_STATE]
        x_upd = x_pred + (pxz_t * gain[:, :, N_STATE:]).sum(axis=1)
        P_upd = P_pred - pxz_t.transpose(0, 2, 1) @ gain[:, :, :N_STATE]
        P_upd += P_upd.transpose(0, 2, 1)
        P_upd *= 0.5
        nis = (innovation * gain[:, :, N_STATE]).sum(axis=1).tolist()
        q_upd = _fold(q_ref_next, x_upd[:, ATT])
        x_upd[:, ATT] = 0.0
        for i, (est, job) in enumerate(zip(ests, batch)):
            est.stage(Staged(est.version, (job[1], thrust_cmd[i], tuple(rates_cmd[i].tolist())), job[4],
                             (x_pred[i], P_pred[i], q_ref_next[i], float(lag[i][0]), float(lag[i][1])),
                             (x_upd[i], P_upd[i], q_upd[i]), UpdateResult(innovation[i], nis[i])))
        return v

    @staticmethod
    def _propagate(w, thrust_gains, aug, q_ref, thrust_mean):
        """SigmaPropagator.propagate for V vehicles: (states (V, 18, 37), q_ref_next (V, 4))."""
        v, n = len(w), N_POINTS
        y = w @ aug
        out = y[:, :N_STATE]
        halves = y[:, N_STATE:].reshape(v, 4, 3, n)  # [vehicle, component, vector, point]
        angle = np.sqrt((halves * halves).sum(axis=1))
        quats = np.empty((v, 4, 3, n))
        np.cos(angle, out=quats[:, 0])
        scale = np.sin(angle)
        scale /= angle
        np.multiply(halves[:, :3], scale[:, None], out=quats[:, 1:])
        q_ref_next = _hemisphere_normalize(_quat_mul(q_ref, quats[:, :, 2, 0]))
        a = _quat_mul(q_ref_next * np.array((1.0, -1.0, -1.0, -1.0)), q_ref)
        t = -thrust_mean[:, None]
        left = np.concatenate((t * q_ref, q_ref, 0.5 * a, a), axis=1) @ model._CHAIN
        outer = quats[:, :, None, :1] * quats[:, None, :, 1:]  # [vehicle, l, j, s, point]
        chain = left.reshape(v, 19, 32) @ outer.reshape(v, 32, n)
        out[:, :6] += thrust_gains @ (chain[:, 0:6] * chain[:, 6:12])
        w_half, v_half = chain[:, 12], chain[:, 13:16]
        s_half = np.sqrt((v_half * v_half).sum(axis=1))
        ratio = np.arctan(s_half / w_half)
        ratio /= np.maximum(s_half, model._TINY)
        np.multiply(chain[:, 16:19], ratio[:, None], out=out[:, ATT])
        return out, q_ref_next
