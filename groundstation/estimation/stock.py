"""The reference implementation: filterpy's UnscentedKalmanFilter, one model call per sigma point.

Slow, but it is the library's own UKF, so `ForceEstimator` is tested against it."""

from __future__ import annotations

from filterpy.kalman import UnscentedKalmanFilter

from groundstation.config import EstimatorConfig, VehicleConfig
from groundstation.estimation import model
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

    def _predict_moments(self, x, P, Q, dt_s, model_args):
        ukf = self._ukf
        ukf.x, ukf.P, ukf.Q = x.copy(), P.copy(), Q
        ukf.predict(dt=dt_s, **model_args)
        return ukf.x.copy(), ukf.P.copy()

    def _update_moments(self, x, P, z):
        ukf = self._ukf
        ukf.x, ukf.P = x.copy(), P.copy()
        # filterpy's update reuses the sigma points its predict drew; draw them from this (x, P)
        # so that a second update at the same time, or a reset in between, is handled right
        ukf.sigmas_f = self._points.sigma_points(ukf.x, ukf.P)
        ukf.update(z)
        return ukf.x.copy(), ukf.P.copy(), ukf.y.copy(), ukf.S.copy()
