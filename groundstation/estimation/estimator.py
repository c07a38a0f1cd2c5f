"""The ground station's force estimator: the same UKF as `StockUKF`, in as few numpy calls as possible.

At 18 states the cost is Python and numpy call overhead (1-3 µs a call on these tiny arrays),
not flops, so the hot path is written for the number of calls: every sigma point in one batch
(model.SigmaPropagator, accel.BatchedAccel), the mean-only maths in plain floats (model.*_one),
the linear pose measurement in closed form, LAPACK called directly, whatever depends on dt only
cached.
`python -m bench.ukf` measures it against StockUKF and checks that both give the same numbers.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import blas, lapack

from groundstation.config import EstimatorConfig, VehicleConfig
from groundstation.estimation import accel, model
from groundstation.estimation.base import ErrorStateUKF
from groundstation.estimation.layout import ATT, MEASURED, N_MEAS, N_STATE, POS
from groundstation.types import Pose

N_POINTS = 2 * N_STATE + 1
assert MEASURED.tolist() == list(range(N_STATE)[POS]) + list(range(N_STATE)[ATT])
_MEASURED = MEASURED.tolist()


class ForceEstimator(ErrorStateUKF):
    """Same maths as `StockUKF` (filterpy's Merwe sigma points and weights, the unscented
    transform of the process model, the Kalman update), batched and lean."""

    def __init__(self, vehicle_cfg: VehicleConfig, estimator_cfg: EstimatorConfig):
        super().__init__(vehicle_cfg, estimator_cfg)
        points = self._points  # filterpy's: the weights and λ are the library's
        lambda_ = points.alpha**2 * (N_STATE + points.kappa) - N_STATE  # as sigma_points has it
        self._sigma_scale = lambda_ + N_STATE  # the points are x ± the rows of chol((n + λ) P)
        wm, wc = points.Wm, points.Wc
        self._wm, self._wc = wm.copy(), wc.copy()
        assert np.all(wc[1:] == wc[1])  # Merwe's: one weight for all but the centre (the IMU update uses it)
        # filterpy's unscented_transform is x = Σ Wm χ, P = Σ Wc (χ − x)(χ − x)ᵀ + Q. With Wc ≥ 0
        # (the shipped tuning) that is P = E Eᵀ, E = [(χ − x) diag(√Wc) | chol(Q)], and both x
        # and the centred, weighted points come from one matmul: χ [Wm | (I − Wm 1ᵀ) diag(√Wc)].
        self._sqrt_weights = bool(np.all(wc >= 0.0))
        if self._sqrt_weights:
            centre = (np.eye(N_POINTS) - wm[:, None]) * np.sqrt(wc)
            self._moments = np.hstack((wm[:, None], centre))
            self._spread = np.zeros((N_STATE, 1 + N_POINTS + N_STATE))  # [x | E]
            self._spread_factor = None
        self._propagator = model.SigmaPropagator(self._params, N_POINTS)
        self._accel = accel.BatchedAccel(self._params, N_POINTS)
        self._mean_model = model.MeanModel(self._params)
        self._q_terms = model.process_noise_terms(estimator_cfg)
        self._noise = model.DtCache(self._noise_terms)
        self._meas_flat = (MEASURED[:, None] * N_STATE + MEASURED).ravel()  # P[M, M] in P.take
        self._rhs = np.empty((N_MEAS, N_STATE + 1))  # [P[M, :] | innovation]
        self._rhs_imu = np.empty((accel.N_ACCEL, N_STATE + 1))  # [P_xzᵀ | innovation]

    def _params_changed(self) -> None:
        # the propagator's and the look-ahead's dt terms hold drag and T2; Q does not depend on them
        self._propagator.set_params(self._params)
        self._accel.set_params(self._params)
        self._mean_model = model.MeanModel(self._params)

    # ---- predict: the unscented transform of the process model ----------------------------
    def _noise_terms(self, dt_s):
        t = self._q_terms
        Q = t[0] * dt_s + t[1] * dt_s**2 + t[2] * dt_s**3
        return Q, np.linalg.cholesky(Q)

    def _draw_sigma_points(self, x, P) -> tuple[np.ndarray, np.ndarray]:
        """(filterpy's MerweScaledSigmaPoints.sigma_points(x, P), transposed (one point a column),
        in the propagator's buffer: x, then x ± the rows of U; U upper triangular, Uᵀ U = (n + λ) P).

        filterpy builds the 37 rows in a Python loop around scipy.linalg.cholesky: 125 µs here.
        The same points from LAPACK's dpotrf (the routine scipy.linalg.cholesky calls, without
        its input checks) and two vectorized adds: 17 µs; with np.linalg.cholesky 29 µs (its
        wrapper costs several times the 18x18 factorisation)."""
        U, info = lapack.dpotrf(self._sigma_scale * P, lower=0, clean=1, overwrite_a=1)
        if info != 0:
            raise np.linalg.LinAlgError("P is not positive definite")
        sigmas = self._propagator.sigmas
        x_col = x[:, None]
        sigmas[:, 0] = x
        np.add(x_col, U.T, out=sigmas[:, 1:N_STATE + 1])
        np.subtract(x_col, U.T, out=sigmas[:, N_STATE + 1:])
        return sigmas, U

    def _predict_moments(self, dt_s, thrust_mean, rates_cmd):
        self._draw_sigma_points(self._x, self._P)
        # the centre point is x: the propagator takes reference_after's q_ref_next from its turn
        sigmas_f, q_ref_next = self._propagator.propagate(dt_s, thrust_mean, rates_cmd, self._q_ref)
        Q, Q_factor = self._noise(dt_s)
        if self._sqrt_weights:
            spread = self._spread
            if Q_factor is not self._spread_factor:  # dt changed
                spread[:, 1 + N_POINTS:] = self._spread_factor = Q_factor
            np.matmul(sigmas_f, self._moments, out=spread[:, :1 + N_POINTS])
            e = spread[:, 1:]
            return spread[:, 0].copy(), e @ e.T, q_ref_next  # syrk: exactly symmetric
        x_new = sigmas_f @ self._wm
        d = sigmas_f - x_new[:, None]
        P_new = (d * self._wc) @ d.T + Q
        return x_new, 0.5 * (P_new + P_new.T), q_ref_next

    # ---- updates: the pose in closed form, the accelerometer through the sigma points ----------
    def _update_moments(self, x, P, z):
        # h(x) = x[M] is linear, and the sigma points reproduce the mean and covariance exactly
        # (Σ Wm χ = x, Σ Wc (χ − x)(χ − x)ᵀ = P), so the unscented update is the Kalman update:
        #   z_pred = Σ Wm χ[M] = x[M],  S = Σ Wc (χ[M] − z_pred)(…)ᵀ + R = P[M, M] + R,
        #   P_xz = Σ Wc (χ − x)(χ[M] − z_pred)ᵀ = P[:, M],
        # exactly, not to some order: the unscented transform is exact for a linear function.
        # What remains is round-off (StockUKF re-squares the Cholesky factor), ~1e-15 relative.
        # The correction is _correct_with's (cho_solve/solve would give S⁻¹ [P[M, :] | ν]
        # instead, for one more matmul and without the symmetry).
        if self._failed:  # P is the one the failed predict could not factor: StockUKF fails too
            raise np.linalg.LinAlgError("the filter failed")
        xs = x.tolist()
        innovation = [zi - xs[i] for zi, i in zip(z, _MEASURED)]
        S = P.take(self._meas_flat).reshape(N_MEAS, N_MEAS)
        S += self._R
        rhs = self._rhs  # C order: rhs.T is the Fortran array BLAS takes, without a copy
        rhs[:3, :N_STATE] = P[POS]  # P[M, :], M = [POS, ATT]: two slices cost less than a take
        rhs[3:, :N_STATE] = P[ATT]
        rhs[:, N_STATE] = innovation
        x_new, P_new, nis = self._correct_with(x, P, S, rhs)
        return x_new, P_new, np.array(innovation), nis

    def _imu_update_moments(self, x, P, z, thrust_m_s2):
        # h is nonlinear in δθ: filterpy's unscented update, batched. With χ_i − x = ±U_i (the
        # centre's is 0) and one weight Wc₁ for all the other points,
        #   P_xz = Σ Wc_i (χ_i − x)(h_i − z_pred)ᵀ = Wc₁ Uᵀ (h₊ − h₋)ᵀ    (z_pred cancels),
        #   S = Σ Wc_i (h_i − z_pred)(h_i − z_pred)ᵀ + R_imu,
        # and then the same Kalman correction as a pose's.
        if self._failed:
            raise np.linalg.LinAlgError("the filter failed")
        sigmas, U = self._draw_sigma_points(x, P)
        h = self._accel.measure(sigmas, self._q_ref, thrust_m_s2)
        z_pred = h @ self._wm
        dh = h - z_pred[:, None]
        S = (dh * self._wc) @ dh.T + self._R_imu
        rhs = self._rhs_imu
        rhs[:, :N_STATE] = (self._wc[1] * (h[:, 1:N_STATE + 1] - h[:, N_STATE + 1:])) @ U
        innovation = z - z_pred
        rhs[:, N_STATE] = innovation
        x_new, P_new, nis = self._correct_with(x, P, S, rhs)
        return x_new, P_new, innovation, nis

    @staticmethod
    def _correct_with(x, P, S, rhs):
        """(x + K ν, P − K S Kᵀ, NIS) for K = P_xz S⁻¹, from S and rhs = [P_xzᵀ | ν] (C order).
        With S = L Lᵀ, W = L⁻¹ P_xzᵀ and u = L⁻¹ν (one triangular solve):
          K ν = P_xz S⁻¹ ν = Wᵀ u,  K S Kᵀ = P_xz S⁻¹ P_xzᵀ = Wᵀ W,  NIS = νᵀ S⁻¹ ν = uᵀ u,
        and P − Wᵀ W is exactly symmetric (Wᵀ W is a syrk)."""
        chol, info = lapack.dpotrf(S, lower=1, clean=1, overwrite_a=1)
        if info != 0:
            raise np.linalg.LinAlgError("S is not positive definite")
        # [Wᵀ; uᵀ] = [P_xzᵀ | ν]ᵀ L⁻ᵀ by BLAS's dtrsm (LAPACK's dtrtrs is threaded in OpenBLAS,
        # and the hand-off to its worker threads stalled for milliseconds on a loaded machine)
        sol = blas.dtrsm(1.0, chol, rhs.T, side=1, lower=1, trans_a=1)
        w_t, u = sol[:N_STATE], sol[N_STATE]
        nis = sum(v * v for v in u.tolist())
        return x + w_t @ u, P - w_t @ w_t.T, nis

    # ---- the mean-only maths in floats ---------------------------------------------------------
    def _look_ahead(self, dt_s, thrust_mean, rates_cmd):
        return self._mean_model.look_ahead(self._x, self._q_ref, dt_s, thrust_mean, rates_cmd)

    def _measurement(self, pose: Pose) -> list:
        return (np.asarray(pose.position_ned_m, float).tolist()
                + model.attitude_error(self._q_ref, pose.q_frd_to_ned))

    def _fold_attitude(self, q_ref, dtheta):
        return model.fold_attitude(q_ref, dtheta)
