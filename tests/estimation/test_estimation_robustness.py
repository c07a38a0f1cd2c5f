"""Long-run covariance health, the small API's contracts, and its misuse errors."""

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints

from groundstation import frames
from groundstation.estimation import ForceEstimator
from groundstation.estimation.layout import FORCE, N_STATE, TORQUE
from quadrotor_truth import Quadrotor, attitude_error_deg, fly, hover_command


def test_default_sigma_weights_are_not_negative(cfg):
    """With no negative weight the unscented covariance is a sum of outer products: never indefinite."""
    e = cfg.estimator
    points = MerweScaledSigmaPoints(N_STATE, e.sigma_alpha, e.sigma_beta, e.sigma_kappa)
    assert np.all(points.Wc >= 0.0) and np.all(points.Wm >= 0.0)


def test_sixty_seconds_of_rough_flight_keep_P_positive_definite(cfg):
    """60 s at 100 Hz: setpoint hops, yawing, rate-command noise, forces and torques changing."""
    rng = np.random.default_rng(21)
    vehicle = Quadrotor.from_config(cfg.vehicle)
    est = ForceEstimator(cfg.vehicle, cfg.estimator)
    est.initialize(vehicle.pose(0.0, rng, 0.0005, np.deg2rad(0.1)))
    hold = np.zeros(3)

    def rough(t_s, v):
        nonlocal hold
        if round(t_s * 100) % 150 == 0:
            hold = rng.uniform(-1.0, 1.0, 3)
            v.force_ned_n = rng.normal(0.0, 1.0, 3)
            v.torque_frd_nm = rng.normal(0.0, 0.005, 3)
        thrust, rates = hover_command(v, hold, yaw_rad=0.7 * t_s)
        return thrust, rates + rng.normal(0.0, 0.3, 3)

    worst_deg, min_eig = 0.0, np.inf
    for k, (t_s, v, s) in enumerate(fly(est, vehicle, 60.0, rough, rng, substeps=1)):
        assert s.healthy, f"unhealthy at {t_s:.2f} s"
        worst_deg = max(worst_deg, attitude_error_deg(v.q_frd_to_ned, s.q_frd_to_ned))
        if k % 100 == 0:
            min_eig = min(min_eig, np.linalg.eigvalsh(est.covariance).min())
    assert min_eig > 0.0
    assert worst_deg < 1.0
    assert np.linalg.norm(s.force_ned_n - vehicle.force_ned_n) < 0.3


def _hovering(cfg, seconds, force_ned_n=np.zeros(3)):
    rng = np.random.default_rng(4)
    vehicle = Quadrotor.from_config(cfg.vehicle)
    vehicle.force_ned_n = force_ned_n
    est = ForceEstimator(cfg.vehicle, cfg.estimator)
    est.initialize(vehicle.pose(0.0, rng, 0.0005, np.deg2rad(0.1)))
    for _ in fly(est, vehicle, seconds, lambda t, v: hover_command(v, np.zeros(3)), rng):
        pass
    return est, vehicle, rng


def test_reset_force_forgets_force_and_torque_and_reconverges(cfg):
    est, vehicle, rng = _hovering(cfg, 2.0, np.array([0.0, 0.0, -1.5]))  # like a ground reaction
    assert est.state().force_ned_n[2] < -1.4
    before = est.state()
    est.reset_force()
    after, P = est.state(), est.covariance
    assert np.all(after.force_ned_n == 0.0) and np.all(after.torque_frd_nm == 0.0)
    np.testing.assert_array_equal(after.position_ned_m, before.position_ned_m)
    assert np.all(P[FORCE, :][:, :12] == 0.0) and np.all(P[TORQUE, :][:, :12] == 0.0)
    assert after.force_sigma_n.min() > 0.5  # back to the start-up uncertainty
    vehicle.force_ned_n = np.zeros(3)  # the vehicle left the ground
    for _ in fly(est, vehicle, 1.0, lambda t, v: hover_command(v, np.zeros(3)), rng):
        pass
    assert np.linalg.norm(est.state().force_ned_n) < 0.1


def test_predicted_is_a_mean_only_look_ahead_without_side_effects(cfg):
    est, vehicle, _ = _hovering(cfg, 1.0)
    state, P = est.state(), est.covariance
    thrust, rates = frames.GRAVITY_M_S2 + 1.0, np.array([0.0, 0.0, 1.0])
    ahead = est.predicted(est.t_s + 0.02, thrust, rates)
    assert ahead.t_s == pytest.approx(est.t_s + 0.02)
    np.testing.assert_array_equal(est.covariance, P)
    np.testing.assert_array_equal(est.state().position_ned_m, state.position_ned_m)
    # the same inputs through the full predict land on the same mean, up to the UT's second order
    est.predict(est.t_s + 0.02, thrust, rates)
    after = est.state()
    np.testing.assert_allclose(ahead.position_ned_m, after.position_ned_m, atol=1e-7)
    np.testing.assert_allclose(ahead.velocity_ned_m_s, after.velocity_ned_m_s, atol=1e-6)
    assert attitude_error_deg(ahead.q_frd_to_ned, after.q_frd_to_ned) < 1e-4
    assert est.predicted(est.t_s - 1.0).t_s == est.t_s  # never predicts backwards


def test_misuse_is_refused(cfg):
    vehicle = Quadrotor.from_config(cfg.vehicle)
    est = ForceEstimator(cfg.vehicle, cfg.estimator)
    with pytest.raises(RuntimeError):
        est.predict(0.01, frames.GRAVITY_M_S2, np.zeros(3))
    est.initialize(vehicle.pose(1.0, np.random.default_rng(0), 0.0005, 0.002))
    with pytest.raises(ValueError):
        est.predict(0.5, frames.GRAVITY_M_S2, np.zeros(3))
    est.predict(1.01, frames.GRAVITY_M_S2, np.zeros(3))
    with pytest.raises(ValueError):
        est.update(vehicle.pose(1.02, np.random.default_rng(0), 0.0005, 0.002))


def test_a_broken_covariance_is_reported_not_raised(cfg):
    est, vehicle, rng = _hovering(cfg, 0.2)
    est._P[:] = -np.eye(18)  # what a diverged filter would hold
    t_s = est.t_s + 0.01
    est.predict(t_s, frames.GRAVITY_M_S2, np.zeros(3))  # the control loop must keep running
    assert not est.state().healthy
    assert np.isnan(est.update(vehicle.pose(t_s, rng, 0.0005, 0.002)).nis)
    est.initialize(vehicle.pose(t_s, rng, 0.0005, 0.002))
    assert est.state().healthy
