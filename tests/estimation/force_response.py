"""Speed and noise of the force estimate, with and without accelerometer fusion, on the RK4 truth.

Speed: a 1 N step along north on the hovering vehicle (noise-free poses and an ideal accelerometer,
so the numbers are the filter's deterministic response): when f̂ reaches 10, 50 and 90 %, and its
lag ∫(1 − f̂/F) dt, the mean delay, which is what a slowly varying push sees (f̂(t) ≈ f(t − lag)).
Noise: |f̂| of a vehicle at rest in exact hover, noisy poses (0.5 mm, 0.1°) and, when fused, an
accelerometer with [estimator] accel_meas_noise_m_s2 of white noise, at 100 Hz like the poses.

    python tests/estimation/force_response.py    # the speed/noise curve over force_noise_n_per_sqrt_s
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from groundstation import frames
from groundstation.estimation import ForceEstimator, ImuSample
from groundstation.types import Pose
from quadrotor_truth import POSE_SIGMA_M, POSE_SIGMA_RAD, Quadrotor, fly, hover_command

STEP_AT_S = 2.0  # after start-up transients
RATE_HZ = 100.0


@dataclass(frozen=True)
class StepResponse:
    t10_s: float  # after the step, when f̂ along it first reaches 10 % of it
    t50_s: float
    t90_s: float
    lag_s: float  # ∫ (1 − f̂/F) dt over the 2 s after the step
    at_100ms: float  # f̂/F 0.1 s after the step

    @property
    def rise_s(self) -> float:
        """The 10 %–90 % rise time."""
        return self.t90_s - self.t10_s


def step_response(vehicle_cfg, estimator_cfg, imu: bool) -> StepResponse:
    rng = np.random.default_rng(0)
    vehicle = Quadrotor.from_config(vehicle_cfg)
    est = ForceEstimator(vehicle_cfg, estimator_cfg)
    est.initialize(vehicle.pose(0.0, rng, 0.0, 0.0))
    force = np.array([1.0, 0.0, 0.0])

    def hover(t_s, v):
        v.force_ned_n = force if t_s >= STEP_AT_S - 1e-9 else np.zeros(3)
        return hover_command(v, np.zeros(3))

    rows = [(t, s.force_ned_n @ force) for t, _, s in
            fly(est, vehicle, STEP_AT_S + 2.0, hover, rng, RATE_HZ, position_sigma_m=0.0, attitude_sigma_rad=0.0,
                imu_sigma_m_s2=0.0 if imu else None)]
    t = np.array([r[0] for r in rows]) - STEP_AT_S
    along = np.array([r[1] for r in rows])
    after = t > 1e-9

    def crossing(level):
        i = int(np.argmax(after & (along >= level)))  # the first pose at or above it; linear in between
        return float(t[i - 1] + (level - along[i - 1]) / (along[i] - along[i - 1]) * (t[i] - t[i - 1]))

    # f̂ is piecewise linear between poses near enough: the trapezoid rule, from the step on
    lag = float(np.trapezoid(1.0 - np.concatenate(([along[~after][-1]], along[after])),
                             np.concatenate(([0.0], t[after]))))
    return StepResponse(crossing(0.1), crossing(0.5), crossing(0.9), lag, float(along[np.argmin(np.abs(t - 0.1))]))


def hover_noise(vehicle_cfg, estimator_cfg, imu: bool, seconds: float = 50.0) -> tuple[float, float]:
    """(RMS, max) of |f̂| N, after the first 3 s, for a vehicle at rest in exact hover (c = g)."""
    rng = np.random.default_rng(8)
    est = ForceEstimator(vehicle_cfg, estimator_cfg)
    at_rest = np.array([0.0, 0.0, -frames.GRAVITY_M_S2])  # what the accelerometer reads in hover

    def pose(t_s):
        return Pose(t_s, rng.normal(0.0, POSE_SIGMA_M, 3), frames.quat_exp(rng.normal(0.0, POSE_SIGMA_RAD, 3)))

    est.initialize(pose(0.0))
    dt_s, norms = 1.0 / RATE_HZ, []
    for k in range(1, int(seconds * RATE_HZ) + 1):
        t_s = k * dt_s
        if imu:  # half a period before each pose, as fly() has it
            est.predict(t_s - 0.5 * dt_s, frames.GRAVITY_M_S2, np.zeros(3))
            est.update_imu(ImuSample(t_s - 0.5 * dt_s, at_rest + rng.normal(0.0, estimator_cfg.accel_meas_noise_m_s2)))
        est.predict(t_s, frames.GRAVITY_M_S2, np.zeros(3))
        est.update(pose(t_s))
        norms.append(np.linalg.norm(est.state().force_ned_n))
    norms = np.array(norms[int(3 * RATE_HZ):])
    return float(np.sqrt(np.mean(norms**2))), float(norms.max())


def main() -> None:
    from groundstation import config

    cfg = config.load()
    print("force_noise   accel σ  |  t10 ms  t50 ms  t90 ms  10-90 ms  lag ms  f̂(0.1 s)  |  |f̂| RMS N  max N")
    for accel_sigma in (None, 0.1, 0.3, 1.0):
        for q in (0.15, 0.2, 0.25, 0.28, 0.3, 0.35, 0.5, 0.7, 1.0):
            e = dataclasses.replace(cfg.estimator, force_noise_n_per_sqrt_s=q,
                                    accel_meas_noise_m_s2=(accel_sigma,) * 3 if accel_sigma else
                                    cfg.estimator.accel_meas_noise_m_s2)
            s = step_response(cfg.vehicle, e, accel_sigma is not None)
            rms, peak = hover_noise(cfg.vehicle, e, accel_sigma is not None)
            sigma = "  (none)" if accel_sigma is None else f"{accel_sigma:8.2f}"
            print(f"{q:11.2f}  {sigma}  |  {s.t10_s * 1e3:6.1f}  {s.t50_s * 1e3:6.1f}  {s.t90_s * 1e3:6.1f}  "
                  f"{s.rise_s * 1e3:8.1f}  {s.lag_s * 1e3:6.1f}  {s.at_100ms:8.2f}  |  {rms:10.3f}  {peak:5.3f}", flush=True)


if __name__ == "__main__":
    main()
