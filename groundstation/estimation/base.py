"""The error-state UKF around the process model: everything but the sigma-point arithmetic.

Attitude lives on the manifold as q = q_ref ⊗ exp(δθ): predict moves q_ref with the mean's
rotation and re-expresses each sigma point's attitude about it, update measures δθ against q_ref
and folds the corrected δθ back into q_ref (a reset). δθ thus stays small, so plain vector sums
of sigma points are correct and nothing wraps at ±π. The two subclasses differ in how they do the
arithmetic: StockUKF is the readable reference (filterpy's UKF, one model call per sigma point, and
the generic `frames` / `model` functions this class uses by default); ForceEstimator overrides the
hooks below with lean versions of the same maths (see estimator.py), so testing one against the
other checks the lean code. Measurements: a pose (update) and, when the vehicle streams it, an
accelerometer sample (update_imu, imu.py for the order the loop fuses them in).
"""

from __future__ import annotations

import abc
import math
import operator
from typing import TYPE_CHECKING

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints

from groundstation import frames
from groundstation.config import EstimatorConfig, VehicleConfig
from groundstation.estimation import accel, model
from groundstation.estimation.layout import ATT, FORCE, N_MEAS, N_STATE, POS, RATES, TORQUE, VEL
from groundstation.estimation.state import EstimatorState, PredictedState, UpdateResult
from groundstation.types import Pose

if TYPE_CHECKING:
    from groundstation.estimation.imu import ImuSample

# 1-σ at start-up for what a single pose does not tell (position and attitude use the measurement σ)
INITIAL_VELOCITY_SIGMA_M_S = 0.2
INITIAL_RATES_SIGMA_RAD_S = 0.2
INITIAL_FORCE_SIGMA_N = 1.0
INITIAL_TORQUE_SIGMA_NM = 0.02
# beyond these 1-σ the estimate is no use to the controller (a long mocap gap, a diverged filter)
HEALTHY_MAX_SIGMA = ((POS, 0.5), (VEL, 2.0), (RATES, 5.0), (ATT, 0.3), (FORCE, 10.0), (TORQUE, 1.0))
TIME_TOLERANCE_S = 1e-6
_ZEROS = [0.0] * N_STATE
HEALTHY_MAX_VARIANCE = [0.0] * N_STATE  # per state, from HEALTHY_MAX_SIGMA
for _block, _sigma in HEALTHY_MAX_SIGMA:
    HEALTHY_MAX_VARIANCE[_block] = [_sigma**2] * (_block.stop - _block.start)


class ErrorStateUKF(abc.ABC):
    """predict/update/predicted/reset_force/state over the 18 states of `layout`."""

    def __init__(self, vehicle_cfg: VehicleConfig, estimator_cfg: EstimatorConfig):
        self._params = model.ModelParams.from_config(vehicle_cfg)
        self._cfg = estimator_cfg
        self._points = MerweScaledSigmaPoints(N_STATE, estimator_cfg.sigma_alpha,
                                              estimator_cfg.sigma_beta, estimator_cfg.sigma_kappa)
        self._R = np.diag([estimator_cfg.position_noise_m**2] * 3
                          + [estimator_cfg.attitude_noise_rad**2] * 3)
        self.set_accel_noise(estimator_cfg.accel_meas_noise_m_s2)
        self._t_s: float | None = None

    # ---- the two ways of doing the sigma-point arithmetic -----------------------------------
    @abc.abstractmethod
    def _predict_moments(self, dt_s, thrust_mean, rates_cmd) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, P, q_ref_next) dt_s on from (self._x, self._P, self._q_ref): model.propagate about
        reference_after's q_ref_next and the unscented transform, with Q = process_noise(dt_s)."""

    @abc.abstractmethod
    def _update_moments(self, x, P, z) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """(x, P, innovation, NIS) after fusing z = h(x) + v, v ~ (0, R); P exactly symmetric
        (the Cholesky factorisation of the next predict reads one half)."""

    @abc.abstractmethod
    def _imu_update_moments(self, x, P, z, thrust_m_s2) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """As _update_moments for an accelerometer sample z (3,), h = accel.measure(x, q_ref,
        thrust_m_s2, params), R = R_imu, through the sigma points of (x, P)."""

    def _params_changed(self) -> None:
        """Hook: self._params was replaced (drop whatever was built from the old ones)."""

    # ---- the mean-only arithmetic: generic here, lean in ForceEstimator ---------------------
    def _process_noise(self, dt_s: float) -> np.ndarray:
        return model.process_noise(dt_s, self._cfg)

    def _reference_after(self, dt_s: float, rates_cmd: np.ndarray) -> np.ndarray:
        return model.reference_after(self._x, self._q_ref, dt_s, rates_cmd, self._params)

    def _look_ahead(self, dt_s, thrust_mean, rates_cmd) -> tuple[np.ndarray, np.ndarray]:
        """The mean state dt_s on and its attitude, the filter unchanged."""
        q_ref_next = self._reference_after(dt_s, rates_cmd)
        x = model.propagate(self._x[None], dt_s, thrust_mean, rates_cmd, self._q_ref, q_ref_next,
                            self._params)[0]
        return x, (self._fold_attitude(q_ref_next, x[ATT]) if x[ATT].any() else q_ref_next)

    def _measurement(self, pose: Pose) -> np.ndarray:
        """z: the pose's position and its attitude error about q_ref (6 values, in the form the
        subclass's _update_moments takes)."""
        attitude_error = frames.quat_log(frames.quat_mul(frames.quat_conj(self._q_ref),
                                                         pose.q_frd_to_ned))
        return np.concatenate((np.asarray(pose.position_ned_m, float), attitude_error))

    def _fold_attitude(self, q_ref: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
        """q_ref ⊗ exp(δθ), normalized."""
        return frames.quat_normalize(frames.quat_mul(q_ref, frames.quat_exp(dtheta)))

    @staticmethod
    def _nis_of(innovation: np.ndarray, S: np.ndarray) -> float:
        return float(innovation @ np.linalg.solve(S, innovation))

    # ---- public API -------------------------------------------------------------------------
    @property
    def initialized(self) -> bool:
        return self._t_s is not None

    @property
    def t_s(self) -> float | None:
        return self._t_s

    @property
    def covariance(self) -> np.ndarray:
        """A copy of P (18, 18) in the `layout` order (attitude: body-FRD error about the estimate)."""
        self._require_initialized()
        return self._P.copy()

    def initialize(self, pose: Pose, t_s: float | None = None) -> None:
        """Start from one pose at rest: zero velocity, rates, force and torque (t_s: pose time by default)."""
        self._t_s = float(pose.t_s if t_s is None else t_s)
        self._q_ref = frames.quat_normalize(pose.q_frd_to_ned)
        self._x = np.zeros(N_STATE)
        self._x[POS] = pose.position_ned_m
        sigmas = np.empty(N_STATE)
        sigmas[POS] = self._cfg.position_noise_m
        sigmas[VEL] = INITIAL_VELOCITY_SIGMA_M_S
        sigmas[RATES] = INITIAL_RATES_SIGMA_RAD_S
        sigmas[ATT] = self._cfg.attitude_noise_rad
        sigmas[FORCE] = INITIAL_FORCE_SIGMA_N
        sigmas[TORQUE] = INITIAL_TORQUE_SIGMA_NM
        self._P = np.diag(sigmas**2)
        self._thrust_eff_m_s2: float | None = None  # set by the first command: assumed settled
        self._last_inputs = (0.0, np.zeros(3))
        self._thrust_input_m_s2: float | None = None  # the last predict's interval mean: the IMU's c
        self._nis = float("nan")
        self._imu_nis = float("nan")
        self._failed = False

    def predict(self, t_s: float, thrust_m_s2: float, rates_cmd_frd_rad_s) -> None:
        """Advance to t_s with the interval means of the commanded thrust (m/s²) and rates (FRD)."""
        self._require_initialized()
        dt_s = float(t_s) - self._t_s
        if dt_s < -TIME_TOLERANCE_S:
            raise ValueError(f"predict to {t_s:.6f} s is before the filter time {self._t_s:.6f} s")
        rates_cmd = np.asarray(rates_cmd_frd_rad_s, float).reshape(3)
        thrust_cmd = float(thrust_m_s2)
        self._last_inputs = (thrust_cmd, rates_cmd)
        if self._thrust_eff_m_s2 is None:
            self._thrust_eff_m_s2 = thrust_cmd
        if dt_s <= TIME_TOLERANCE_S:
            return
        thrust_next, thrust_mean = model.first_order(
            self._thrust_eff_m_s2, thrust_cmd, dt_s, self._params.thrust_time_constant_s)
        try:
            self._x, self._P, q_ref_next = self._predict_moments(dt_s, thrust_mean, rates_cmd)
        except np.linalg.LinAlgError:
            # P lost definiteness: hold the last estimate, unhealthy until initialize(); time still
            # moves on so the caller's predict/update sequence never breaks
            self._failed = True
        else:
            self._q_ref = q_ref_next
            self._thrust_eff_m_s2 = float(thrust_next)
            self._thrust_input_m_s2 = float(thrust_mean)
        self._t_s = float(t_s)

    def update(self, pose: Pose) -> UpdateResult:
        """Fuse a pose taken at the filter time (call predict(pose.t_s, …) first)."""
        self._require_at(pose.t_s, "pose")
        result = self._update_pose(pose)
        self._nis = result.nis
        return result

    def _update_pose(self, pose: Pose) -> UpdateResult:
        """The pose's measurement, update and reset (ForceEstimator: one compiled call)."""
        z = self._measurement(pose)
        return self._correct(lambda: self._update_moments(self._x, self._P, z), N_MEAS)

    def update_imu(self, sample: ImuSample) -> UpdateResult:
        """Fuse one accelerometer sample taken at the filter time: call predict(sample.t_s, …)
        first, with the commands averaged up to the sample's time, exactly as for a pose (see
        imu.py for the order the loop fuses poses and samples in). Returns the innovation (3,),
        body FRD m/s², and its NIS (χ² with 3 dof when consistent), also in state().imu_nis.

        The measurement is h(x) = Rᵀ(x)·(f − D_drag v)/m − c·e3 (accel.py), with c the mass-
        normalized thrust of the predict that brought the filter here (its interval mean, the input
        that moved the velocity), and noise [estimator] accel_meas_noise_m_s2 per axis.
        HIGHRES_IMU is the mean over PX4's IMU integration interval (IMU_INTEG_RATE, ~5 ms) ending
        at its time_usec: taken here as a sample at t_s.
        The accelerometer's bias is not a state: PX4's HIGHRES_IMU is already corrected by EKF2's
        bias estimate, and a residual bias b (body FRD) reads as a constant offset of f̂ along
        m·R·b (about half of it at the default noises: the poses say there is no force), which
        the hover calibration takes out with the force offset (world-fixed while the yaw is held)."""
        self._require_at(sample.t_s, "IMU sample")
        thrust = self._thrust_input_m_s2 if self._thrust_input_m_s2 is not None else self._thrust_eff_m_s2
        if thrust is None:
            raise ValueError("update_imu needs the thrust input: predict(t_s, thrust, rates) first")
        z = np.asarray(sample.specific_force_frd_m_s2, float).reshape(3)
        result = self._correct(lambda: self._imu_update_moments(self._x, self._P, z, thrust), 3)
        self._imu_nis = result.nis
        return result

    def imu_residual(self, sample: ImuSample) -> np.ndarray:
        """z − h(x̂) (body FRD, m/s²) of an accelerometer sample at the filter time, without fusing
        it: what the accelerometer says beyond the model, for measuring its bias and noise before
        it is trusted (call predict(sample.t_s, …) first, as for update_imu)."""
        self._require_at(sample.t_s, "IMU sample")
        thrust = self._thrust_input_m_s2 if self._thrust_input_m_s2 is not None else self._thrust_eff_m_s2
        if thrust is None:
            raise ValueError("imu_residual needs the thrust input: predict(t_s, thrust, rates) first")
        z = np.asarray(sample.specific_force_frd_m_s2, float).reshape(3)
        return z - accel.measure(self._x, self._q_ref, thrust, self._params)

    def _correct(self, moments, n_meas: int) -> UpdateResult:
        """Apply one measurement update, moments() -> (x, P, innovation, NIS), and the reset; when
        a covariance was not positive definite the filter is marked failed and the result is NaN."""
        try:
            x, P, innovation, nis = moments()
        except np.linalg.LinAlgError:
            self._failed = True
            return UpdateResult(np.full(n_meas, np.nan), float("nan"))
        # reset: the corrected attitude becomes the reference and δθ starts again from zero
        self._q_ref = self._fold_attitude(self._q_ref, x[ATT])
        x[ATT] = 0.0
        self._x = x
        self._P = P
        return UpdateResult(innovation, nis)

    def predicted(self, t_s: float, thrust_m_s2: float | None = None,
                  rates_cmd_frd_rad_s=None) -> PredictedState:
        """Mean state at a later t_s (latency compensation), by default with the last commanded
        inputs held; no covariance and no change to the filter."""
        self._require_initialized()
        dt_s = float(t_s) - self._t_s
        if dt_s <= TIME_TOLERANCE_S:
            return self._snapshot(self._t_s, self._x, self._q_ref)
        thrust_cmd = self._last_inputs[0] if thrust_m_s2 is None else float(thrust_m_s2)
        rates_cmd = (self._last_inputs[1] if rates_cmd_frd_rad_s is None
                     else np.asarray(rates_cmd_frd_rad_s, float).reshape(3))
        thrust_eff = thrust_cmd if self._thrust_eff_m_s2 is None else self._thrust_eff_m_s2
        _, thrust_mean = model.first_order(thrust_eff, thrust_cmd, dt_s,
                                           self._params.thrust_time_constant_s)
        x, q = self._look_ahead(dt_s, thrust_mean, rates_cmd)
        return PredictedState(float(t_s), x[POS], x[VEL], x[RATES], q, x[FORCE], x[TORQUE])

    def reset_force(self) -> None:
        """Forget the external force and torque (e.g. ground contact before take-off)."""
        self._require_initialized()
        for block, sigma in ((FORCE, INITIAL_FORCE_SIGMA_N), (TORQUE, INITIAL_TORQUE_SIGMA_NM)):
            self._x[block] = 0.0
            self._P[block, :] = 0.0
            self._P[:, block] = 0.0
            self._P[block, block] = np.eye(3) * sigma**2

    def shift_force(self, delta_ned_n: np.ndarray) -> None:
        """Add `delta_ned_n` to the force estimate, covariance unchanged: when the thrust model is
        corrected, the part of f̂ it explained moves out of the force states without a transient."""
        self._require_initialized()
        self._x[FORCE] += np.asarray(delta_ned_n, float)

    def set_drag(self, drag_ns_per_m) -> None:
        """The vehicle's own linear drag per world NED axis (N·s/m, (3,) or one number; >= 0), from
        the next predict on: v̇ = g e3 − c R e3 + (f − D v)/m, so that f̂ is the external force only.
        Identified in flight; the state is kept (f̂ moves to the external force over the next steps)."""
        self._params = self._params.with_drag(drag_ns_per_m)
        self._params_changed()

    def set_rate_time_constants(self, rate_time_constant_frd_s) -> None:
        """The onboard rate loop's first-order time constants T2 per body FRD axis (s, (3,) or one
        number; > 0), from the next predict on: ω̇ = (ω_cmd − ω)/T2 + I⁻¹τ per axis. Identified in
        flight from commanded against measured body rates."""
        self._params = self._params.with_rate_time_constants(rate_time_constant_frd_s)
        self._params_changed()

    def set_accel_noise(self, sigma_frd_m_s2) -> None:
        """The accelerometer's 1-σ noise per sample, per body FRD axis (m/s², (3,) or one number;
        > 0), for the next update_imu: e.g. the spread of HIGHRES_IMU measured in the hover."""
        sigma = np.broadcast_to(np.asarray(sigma_frd_m_s2, float), (3,))
        if not np.all(np.isfinite(sigma) & (sigma > 0.0)):
            raise ValueError(f"accel noise = {sigma.tolist()}: expected 3 finite numbers > 0")
        self._R_imu = np.diag(sigma**2)

    @property
    def params(self) -> model.ModelParams:
        """The process model's parameters as they are now (read-only: use the setters)."""
        return self._params

    def state(self) -> EstimatorState:
        self._require_initialized()
        healthy, force_sigma = self._health()
        return EstimatorState(*self._snapshot_fields(self._t_s, self._x, self._q_ref),
                              force_sigma_n=force_sigma, nis=self._nis, healthy=healthy and not self._failed,
                              imu_nis=self._imu_nis)

    def _health(self) -> tuple[bool, np.ndarray]:
        """(every variance > 0 and within HEALTHY_MAX_SIGMA, x, q_ref and P finite; the force's 1-σ
        per NED axis, N) of the filter as it is (ForceEstimator: compiled)."""
        # plain floats (a NaN fails every comparison), one numpy call
        diag = self._P.diagonal().tolist()
        healthy = (all(map(operator.gt, diag, _ZEROS))
                   and all(map(operator.lt, diag, HEALTHY_MAX_VARIANCE))
                   and all(map(math.isfinite, self._x.tolist() + self._q_ref.tolist()))
                   and bool(np.isfinite(self._P).all()))
        return healthy, np.array([math.sqrt(max(d, 0.0)) for d in diag[FORCE]])

    # ---- helpers ----------------------------------------------------------------------------
    def _snapshot(self, t_s: float, x: np.ndarray, q_ref: np.ndarray) -> PredictedState:
        return PredictedState(*self._snapshot_fields(t_s, x, q_ref))

    def _snapshot_fields(self, t_s: float, x: np.ndarray, q_ref: np.ndarray) -> tuple:
        dx, dy, dz = x[ATT].tolist()
        # δθ is exactly zero after an update
        q = self._fold_attitude(q_ref, x[ATT]) if (dx or dy or dz) else q_ref.copy()
        x = x.copy()  # one copy, handed out as views of it
        return t_s, x[POS], x[VEL], x[RATES], q, x[FORCE], x[TORQUE]

    def _require_initialized(self) -> None:
        if self._t_s is None:
            raise RuntimeError("the estimator needs initialize(pose) first")

    def _require_at(self, t_s: float, what: str) -> None:
        self._require_initialized()
        if abs(t_s - self._t_s) > TIME_TOLERANCE_S:
            raise ValueError(f"{what} at {t_s:.6f} s but the filter is at {self._t_s:.6f} s")
