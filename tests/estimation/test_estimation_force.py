"""External force and torque: step response, hover noise, and a gyro-bias-like body torque.

The step numbers come from noise-free poses (the deterministic response of the filter tuned for
σ = 0.5 mm / 0.1°), the noise and the settled accuracy from noisy ones."""

import numpy as np
import pytest

from groundstation import frames
from groundstation.estimation import ForceEstimator
from groundstation.types import Pose
from quadrotor_truth import POSE_SIGMA_M, POSE_SIGMA_RAD, RATE_T2_FRD_S, Quadrotor, fly, hover_command

STEP_AT_S = 2.0  # after start-up transients


def _step_run(cfg, force_ned_n, rng, position_sigma_m, attitude_sigma_rad):
    vehicle = Quadrotor.from_config(cfg.vehicle)
    est = ForceEstimator(cfg.vehicle, cfg.estimator)
    est.initialize(vehicle.pose(0.0, rng, position_sigma_m, attitude_sigma_rad))

    def hover(t_s, v):
        v.force_ned_n = force_ned_n if t_s >= STEP_AT_S - 1e-9 else np.zeros(3)
        return hover_command(v, np.zeros(3))

    rows = [(t, s.force_ned_n) for t, _, s in
            fly(est, vehicle, STEP_AT_S + 2.0, hover, rng, position_sigma_m=position_sigma_m,
                attitude_sigma_rad=attitude_sigma_rad)]
    t = np.array([r[0] for r in rows]) - STEP_AT_S
    return t, np.array([r[1] for r in rows])


@pytest.mark.parametrize("direction", [(1, 0, 0), (0, 1, 0), (0, 0, -1)], ids=["north", "east", "up"])
def test_one_newton_step_response(cfg, direction):
    force = np.array(direction, float)
    t, f_hat = _step_run(cfg, force, np.random.default_rng(0), 1e-12, 1e-12)
    along = f_hat @ force
    at = lambda s: along[np.argmin(np.abs(t - s))]  # noqa: E731
    assert at(0.1) > 0.3
    assert np.all(np.abs(f_hat[t >= 1.0] - force).max(axis=1) < 0.05)
    assert np.abs(f_hat[t < 0.0]).max() < 0.01  # before the push the model explains everything


def test_step_settles_within_five_centinewtons_with_noise(cfg):
    force = np.array([1.0, 0.0, 0.0])
    t, f_hat = _step_run(cfg, force, np.random.default_rng(5), POSE_SIGMA_M, POSE_SIGMA_RAD)
    settled = f_hat[(t >= 1.0) & (t < 2.0)]
    assert np.linalg.norm(settled.mean(axis=0) - force) < 0.05
    assert np.linalg.norm(settled - force, axis=1).max() < 0.2


def test_hover_noise_stays_far_below_the_switching_threshold(cfg):
    """A vehicle at rest in exact hover (c = g, no rates) seen by a noisy mocap for 50 s."""
    rng = np.random.default_rng(8)
    est = ForceEstimator(cfg.vehicle, cfg.estimator)

    def pose(t_s):
        return Pose(t_s, rng.normal(0.0, POSE_SIGMA_M, 3), frames.quat_exp(rng.normal(0.0, POSE_SIGMA_RAD, 3)))

    est.initialize(pose(0.0))
    norms = []
    for k in range(1, 5001):
        est.predict(k * 0.01, frames.GRAVITY_M_S2, np.zeros(3))
        est.update(pose(k * 0.01))
        norms.append(np.linalg.norm(est.state().force_ned_n))
    norms = np.array(norms[300:])
    assert np.sqrt(np.mean(norms**2)) < 0.09
    # single samples peak near 0.2 N; tripping the switch needs 0.3 N held for 0.3 s (30 samples)
    assert norms.max() < 0.25


def test_gyro_bias_reads_as_the_equivalent_body_torque(cfg):
    """A rate-loop offset ω_ss = ω_cmd − b is, in the model, the torque τ = −I b / T2, per axis
    with that axis's T2 (here PX4-like: yaw 0.25 s)."""
    rng = np.random.default_rng(3)
    vehicle = Quadrotor.from_config(cfg.vehicle)
    vehicle.gyro_bias_rad_s = np.array([0.01, -0.008, 0.005])
    vehicle.rate_time_constant_s = RATE_T2_FRD_S
    expected_nm = -np.asarray(cfg.vehicle.inertia_kg_m2) * vehicle.gyro_bias_rad_s / RATE_T2_FRD_S
    est = ForceEstimator(cfg.vehicle, cfg.estimator)
    est.set_rate_time_constants(RATE_T2_FRD_S)
    est.initialize(vehicle.pose(0.0, rng, POSE_SIGMA_M, POSE_SIGMA_RAD))
    rows = [(t, s.torque_frd_nm, s.force_ned_n)
            for t, _, s in fly(est, vehicle, 5.0, lambda t, v: hover_command(v, np.zeros(3)), rng)]
    t = np.array([r[0] for r in rows])
    late = t > 2.0
    torque = np.array([r[1] for r in rows])[late].mean(axis=0)
    force = np.array([r[2] for r in rows])[late].mean(axis=0)
    np.testing.assert_allclose(torque, expected_nm, rtol=0.05, atol=5e-5)  # yaw's is 0.6 mN·m, roll's 6
    assert np.linalg.norm(force) < 0.02  # the torque explains the rate offset, no phantom force
