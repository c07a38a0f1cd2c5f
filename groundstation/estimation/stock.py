"""The reference implementation: filterpy's UnscentedKalmanFilter, one model call per sigma point.

Slow, but it is the library's own UKF, so `ForceEstimator` is tested against it."""

from __future__ import annotations

from filterpy.kalman import UnscentedKalmanFilter

from groundstation.config import EstimatorConfig, VehicleConfig
from groundstation.estimation import accel, model
from groundstation.estimation.base import ErrorStateUKF
from groundstation.estimation.layout import N_MEAS, N_STATE


def _fx(x, dt_s, **model_args):
    return model.propagate(x[None], dt_s, **model_args)[0]


class StockUKF(ErrorStateUKF):
    def __init__(self, vehicle_cfg: VehicleConfig, estimator_cfg: EstimatorConfig):
        super().__init__(vehicle_cfg, estimator_cfg)
        self._ukf = UnscentedKalmanFilter(N_STATE, N_MEAS, dt=None, hx=model.measure, fx=_fx,
                                          points=self._points)
        self._ukf.R = self._R

    def _predict_moments(self, dt_s, thrust_mean, rates_cmd):
        q_ref_next = self._reference_after(dt_s, rates_cmd)
        ukf = self._ukf
        ukf.x, ukf.P, ukf.Q = self._x.copy(), self._P.copy(), self._process_noise(dt_s)
        ukf.predict(dt=dt_s, thrust_mean_m_s2=thrust_mean, rates_cmd_frd_rad_s=rates_cmd,
                    q_ref=self._q_ref, q_ref_next=q_ref_next, params=self._params)
        return ukf.x.copy(), ukf.P.copy(), q_ref_next

    def _update_moments(self, x, P, z):
        return self._filterpy_update(x, P, z)

    def _imu_update_moments(self, x, P, z, thrust_m_s2):
        # filterpy takes a per-call measurement function and noise: the accelerometer's
        return self._filterpy_update(x, P, z, R=self._R_imu, hx=accel.measure, q_ref=self._q_ref,
                                     thrust_m_s2=thrust_m_s2, params=self._params)

    def _filterpy_update(self, x, P, z, **update_args):
        ukf = self._ukf
        ukf.x, ukf.P = x.copy(), P.copy()
        # filterpy's update reuses the sigma points its predict drew; draw them from this (x, P)
        # so that a second update at the same time, or a reset in between, is handled right
        ukf.sigmas_f = self._points.sigma_points(ukf.x, ukf.P)
        ukf.update(z, **update_args)
        P = 0.5 * (ukf.P + ukf.P.T)  # P − K S Kᵀ drifts from symmetric by round-off
        return ukf.x.copy(), P, ukf.y.copy(), self._nis_of(ukf.y, ukf.S)
