"""The ground station's force estimator: the UKF with every sigma point in one model call."""

from __future__ import annotations

import numpy as np
from filterpy.kalman import unscented_transform

from groundstation.estimation import model
from groundstation.estimation.base import ErrorStateUKF


class ForceEstimator(ErrorStateUKF):
    """Same maths as `StockUKF` (filterpy's Merwe sigma points and unscented transform), batched."""

    def _predict_moments(self, x, P, Q, dt_s, model_args):
        sigmas = self._points.sigma_points(x, P)
        sigmas_f = model.propagate(sigmas, dt_s, **model_args)
        return unscented_transform(sigmas_f, self._points.Wm, self._points.Wc, Q)

    def _update_moments(self, x, P, z):
        wc = self._points.Wc
        sigmas = self._points.sigma_points(x, P)
        sigmas_h = model.measure(sigmas)
        z_pred, S = unscented_transform(sigmas_h, self._points.Wm, wc, self._R)
        P_xz = (sigmas - x).T @ (wc[:, None] * (sigmas_h - z_pred))
        K = P_xz @ np.linalg.inv(S)
        innovation = z - z_pred
        return x + K @ innovation, P - K @ (S @ K.T), innovation, S
