"""The ground station's force estimator: the same UKF as `StockUKF`, compiled.

At 18 states the numpy version's cost was its call overhead (1-3 µs a call on these tiny arrays,
~60 calls a step), not its flops; `kernel` runs each step (predict, pose update, accelerometer
update with its reset, the look-ahead, the health check) as one compiled call; the mean's attitude
maths that stays in Python is plain floats (model.fold_attitude).
`python -m bench.ukf` measures it against StockUKF and checks that both give the same numbers.
"""

from __future__ import annotations

import numpy as np

from groundstation.config import EstimatorConfig, VehicleConfig
from groundstation.estimation import kernel, model
from groundstation.estimation.base import HEALTHY_MAX_VARIANCE, ErrorStateUKF
from groundstation.estimation.layout import N_MEAS, N_STATE
from groundstation.estimation.state import UpdateResult
from groundstation.types import Pose


class ForceEstimator(ErrorStateUKF):
    """Same maths as `StockUKF` (filterpy's Merwe sigma points and weights, the unscented
    transform of the process model, the Kalman update), in `kernel`'s compiled steps."""

    def __init__(self, vehicle_cfg: VehicleConfig, estimator_cfg: EstimatorConfig):
        super().__init__(vehicle_cfg, estimator_cfg)
        points = self._points  # filterpy's: the weights and λ are the library's
        lambda_ = points.alpha**2 * (N_STATE + points.kappa) - N_STATE  # as sigma_points has it
        self._sigma_scale = float(lambda_ + N_STATE)  # the points are x ± the rows of chol((n + λ) P)
        self._wm, self._wc = points.Wm.copy(), points.Wc.copy()
        self._q_terms = model.process_noise_terms(estimator_cfg)
        self._packed = kernel.pack_params(self._params)
        self._max_variance = np.array(HEALTHY_MAX_VARIANCE)

    def _params_changed(self) -> None:
        self._packed = kernel.pack_params(self._params)

    def _predict_moments(self, dt_s, thrust_mean, rates_cmd):
        x, P, q_ref_next, ok = kernel.predict(self._x, self._P, self._q_ref, dt_s, thrust_mean, rates_cmd,
                                              self._packed, self._q_terms, self._wm, self._wc, self._sigma_scale)
        if not ok:
            raise np.linalg.LinAlgError("P is not positive definite")
        return x, P, q_ref_next

    def _update_pose(self, pose: Pose) -> UpdateResult:
        if not self._failed:  # else P is the one the failed predict could not factor: StockUKF fails too
            x, P, q_ref, innovation, nis, ok = kernel.update_pose_reset(
                self._x, self._P, self._q_ref, np.ascontiguousarray(pose.position_ned_m, float),
                np.ascontiguousarray(pose.q_frd_to_ned, float), self._R)
            if ok:
                self._x, self._P, self._q_ref = x, P, q_ref
                return UpdateResult(innovation, nis)
        self._failed = True
        return UpdateResult(np.full(N_MEAS, np.nan), float("nan"))

    def _health(self):
        return kernel.health(self._x, self._P, self._q_ref, self._max_variance)

    def _update_moments(self, x, P, z):
        if self._failed:  # P is the one the failed predict could not factor: StockUKF fails too
            raise np.linalg.LinAlgError("the filter failed")
        return self._checked(kernel.update_pose(x, P, z, self._R))

    def _imu_update_moments(self, x, P, z, thrust_m_s2):
        if self._failed:
            raise np.linalg.LinAlgError("the filter failed")
        return self._checked(kernel.update_imu(x, P, self._q_ref, np.array(z, float), float(thrust_m_s2),
                                               self._packed, self._R_imu, self._wm, self._wc, self._sigma_scale))

    @staticmethod
    def _checked(result):
        x, P, innovation, nis, ok = result
        if not ok:
            raise np.linalg.LinAlgError("a covariance is not positive definite")
        return x, P, innovation, nis

    def _look_ahead(self, dt_s, thrust_mean, rates_cmd):
        return kernel.look_ahead(self._x, self._q_ref, dt_s, thrust_mean, rates_cmd, self._packed)

    def _fold_attitude(self, q_ref, dtheta):
        return model.fold_attitude(q_ref, dtheta)
