"""ForceEstimator's compiled pieces (estimation.kernel), each against the generic code StockUKF runs."""

import dataclasses

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints
from scipy.linalg import expm

from groundstation import frames
from groundstation.estimation import ForceEstimator, ImuSample, StockUKF, accel, kernel, model
from groundstation.estimation.base import ErrorStateUKF
from groundstation.estimation.kernel import N_POINTS
from groundstation.estimation.layout import ATT, FORCE, MEASURED, N_STATE, POS, RATES, TORQUE, VEL
from groundstation.estimation.model import drag_factors
from groundstation.types import Pose
from quadrotor_truth import DRAG_NS_PER_M, RATE_T2_FRD_S, Quadrotor

RTOL = 1e-9


def _random_covariance(rng, sigmas):
    """A random SPD matrix with the given 1-σ and random correlations (condition up to ~1e3)."""
    a = rng.normal(size=(N_STATE, N_STATE))
    c = a @ a.T / N_STATE + 1e-3 * np.eye(N_STATE)
    d = np.sqrt(np.diag(c))
    return (c / np.outer(d, d)) * np.outer(sigmas, sigmas)


def _random_state(rng, scale=1.0):
    x = np.empty(N_STATE)
    x[POS] = rng.normal(0.0, 2.0, 3)
    x[VEL] = rng.normal(0.0, 1.0, 3) * scale
    x[RATES] = rng.normal(0.0, 2.0, 3) * scale
    x[ATT] = rng.normal(0.0, 0.05, 3) * scale
    x[FORCE] = rng.normal(0.0, 1.0, 3)
    x[TORQUE] = rng.normal(0.0, 0.02, 3)
    return x


def _pair(cfg, estimator_cfg=None):
    e = estimator_cfg or cfg.estimator
    fast, stock = ForceEstimator(cfg.vehicle, e), StockUKF(cfg.vehicle, e)
    pose = Pose(0.0, np.zeros(3), frames.quat_from_euler(0.1, -0.2, 2.5))
    fast.initialize(pose)
    stock.initialize(pose)
    return fast, stock


def _assert_moments_equal(x_a, P_a, x_b, P_b):
    sigma = np.sqrt(np.diag(P_b))
    assert np.all(np.abs(x_a - x_b) <= RTOL * (np.abs(x_b) + 1e-3))
    assert np.max(np.abs(P_a - P_b) / np.outer(sigma, sigma)) <= RTOL


def _prior_sigmas(rng, e):
    """Random 1-σ of a predicted state: the measured ones 0.5-5x the measurement noise."""
    s = np.empty(N_STATE)
    s[POS] = e.position_noise_m * rng.uniform(0.5, 5.0, 3)
    s[ATT] = e.attitude_noise_rad * rng.uniform(0.5, 5.0, 3)
    s[VEL] = rng.uniform(1e-3, 0.2, 3)
    s[RATES] = rng.uniform(1e-3, 0.2, 3)
    s[FORCE] = rng.uniform(0.01, 1.0, 3)
    s[TORQUE] = rng.uniform(1e-4, 0.02, 3)
    return s


@pytest.mark.parametrize("seed", range(12))
def test_closed_form_update_equals_the_unscented_update(cfg, seed):
    """h(x) = x[M] is linear: the Kalman update in closed form is filterpy's unscented update.

    (Priors much wider than the measurement, an update shrinking σ 1000x, cost both some digits
    in P − K S Kᵀ, the stock one more: against an extended-precision update the closed form was
    the closer of the two in every such case tried.)"""
    rng = np.random.default_rng(seed)
    fast, stock = _pair(cfg)
    P = _random_covariance(rng, _prior_sigmas(rng, cfg.estimator))
    x = _random_state(rng)
    z = x[MEASURED] + rng.normal(0.0, 3.0, 6) * np.sqrt(np.diag(P)[MEASURED])
    x_a, P_a, nu_a, nis_a = fast._update_moments(x.copy(), P.copy(), z.copy())
    x_b, P_b, nu_b, nis_b = stock._update_moments(x.copy(), P.copy(), z.copy())
    _assert_moments_equal(x_a, P_a, x_b, P_b)
    np.testing.assert_allclose(nu_a, nu_b, rtol=RTOL, atol=1e-15)
    assert nis_a == pytest.approx(nis_b, rel=RTOL)
    assert np.array_equal(P_a, P_a.T)  # exactly: the next Cholesky reads one half


@pytest.mark.parametrize("seed", range(8))
def test_batched_accelerometer_update_equals_filterpys(cfg, seed):
    """The accelerometer's update through the sigma points (nonlinear in δθ) against filterpy's
    update with hx = accel.measure, R = R_imu: priors from tight to wide (δθ σ up to 0.5 rad),
    a vehicle with drag, thrust off hover."""
    rng = np.random.default_rng(100 + seed)
    fast, stock = _pair(cfg)
    for f in (fast, stock):
        f.set_drag(DRAG_NS_PER_M)
    sigmas = _prior_sigmas(rng, cfg.estimator)
    sigmas[ATT] *= 10.0 ** rng.uniform(0.0, 2.5, 3)
    P = _random_covariance(rng, sigmas)
    x = _random_state(rng)
    thrust = frames.GRAVITY_M_S2 + rng.normal(0.0, 2.0)
    z = accel.measure(x, fast._q_ref, thrust, fast.params) + rng.normal(0.0, 0.5, 3)
    x_a, P_a, nu_a, nis_a = fast._imu_update_moments(x.copy(), P.copy(), z.copy(), thrust)
    x_b, P_b, nu_b, nis_b = stock._imu_update_moments(x.copy(), P.copy(), z.copy(), thrust)
    _assert_moments_equal(x_a, P_a, x_b, P_b)
    np.testing.assert_allclose(nu_a, nu_b, rtol=RTOL, atol=1e-13)
    assert nis_a == pytest.approx(nis_b, rel=RTOL)
    assert np.array_equal(P_a, P_a.T)
    assert np.all(np.linalg.eigvalsh(P_a) > 0.0)


@pytest.mark.parametrize("seed,scale", [(0, 1.0), (1, 30.0), (2, 0.0)])
def test_batched_accelerometer_is_measure(cfg, seed, scale):
    """kernel.accel_points against accel.measure point by point: δθ from zero (exactly, on some points)
    to ~1.5 rad, any q_ref, drag on every axis."""
    rng = np.random.default_rng(seed)
    params = _params(cfg, "drag+T2")
    points = _random_state(rng, scale)[:, None] + rng.normal(0.0, 0.3, (N_STATE, N_POINTS)) * (scale + 1e-3)
    points[ATT, 1:5] = 0.0
    q_ref = frames.quat_from_euler(*rng.uniform(-np.pi, np.pi, 3))
    thrust = frames.GRAVITY_M_S2 + rng.normal(0.0, 2.0)
    got = kernel.accel_points(np.ascontiguousarray(points.T), q_ref, thrust, kernel.pack_params(params)).T
    want = np.array([accel.measure(p, q_ref, thrust, params) for p in points.T]).T
    assert np.all(np.abs(got - want) <= 1e-12 * (np.abs(want) + 1.0))


def test_update_of_an_indefinite_innovation_covariance_is_refused(cfg):
    fast, _ = _pair(cfg)
    with pytest.raises(np.linalg.LinAlgError):
        fast._update_moments(np.zeros(N_STATE), -np.eye(N_STATE), np.zeros(6))


@pytest.mark.parametrize("seed", range(6))
def test_sigma_points_are_filterpys(cfg, seed):
    rng = np.random.default_rng(seed)
    fast, _ = _pair(cfg)
    P = _random_covariance(rng, np.exp(rng.uniform(np.log(1e-4), 0.0, N_STATE)))
    x = _random_state(rng)
    e = cfg.estimator
    expected = MerweScaledSigmaPoints(N_STATE, e.sigma_alpha, e.sigma_beta, e.sigma_kappa).sigma_points(x, P)
    got, ok = kernel.sigma_points(x, P, fast._sigma_scale)
    assert ok
    spread = np.sqrt(np.diag(P)) * 10.0  # the points are x ± up to √(n + λ) σ
    assert np.all(np.abs(got - expected) <= 1e-12 * (np.abs(x) + spread))


def _params(cfg, vehicle_model: str) -> model.ModelParams:
    params = model.ModelParams.from_config(cfg.vehicle)
    if vehicle_model == "drag+T2":
        params = params.with_drag(DRAG_NS_PER_M).with_rate_time_constants(RATE_T2_FRD_S)
    return params


@pytest.mark.parametrize("vehicle_model", ["default", "drag+T2"])
@pytest.mark.parametrize("seed,scale,dt_s", [(0, 1.0, 0.01), (1, 1.0, 0.004), (2, 10.0, 0.1),
                                             (3, 30.0, 0.1), (4, 0.0, 0.01), (5, 1.0, 1e-4)])
def test_batched_model_is_propagate(cfg, seed, scale, dt_s, vehicle_model):
    """kernel.propagate_points against model.propagate point by point, from zero to large turns
    (scale 30: δθ ~ 1.5 rad and rates ~ 60 rad/s), some points with exactly zero rotation."""
    rng = np.random.default_rng(seed)
    params = _params(cfg, vehicle_model)
    x = _random_state(rng, scale)
    points = x[:, None] + rng.normal(0.0, 0.3, (N_STATE, N_POINTS)) * (scale + 1e-3)
    points[:, 0] = x  # the mean comes first
    points[ATT, 1:5] = 0.0
    points[RATES, 3:7] = 0.0
    points[TORQUE, 3:7] = 0.0
    rates_cmd = np.zeros(3) if scale == 0.0 else rng.normal(0.0, 2.0, 3) * scale
    thrust = frames.GRAVITY_M_S2 + rng.normal(0.0, 2.0)
    q_ref = frames.quat_from_euler(*rng.uniform(-np.pi, np.pi, 3))
    got, q_ref_next = kernel.propagate_points(np.ascontiguousarray(points.T), q_ref, dt_s, thrust, rates_cmd,
                                              kernel.pack_params(params))
    got = got.T
    expected_q = model.reference_after(x, q_ref, dt_s, rates_cmd, params)
    expected = model.propagate(points.T, dt_s, thrust, rates_cmd, q_ref, expected_q, params).T
    np.testing.assert_allclose(q_ref_next, expected_q, rtol=0.0, atol=1e-14)
    assert np.all(np.abs(got - expected) <= 1e-12 * (np.abs(expected) + 1e-3))


@pytest.mark.parametrize("vehicle_model", ["default", "drag+T2"])
def test_look_ahead_is_propagate_of_the_mean(cfg, vehicle_model):
    rng = np.random.default_rng(7)
    params = _params(cfg, vehicle_model)
    for _ in range(20):
        x = _random_state(rng)
        q_ref = frames.quat_from_euler(*rng.uniform(-np.pi, np.pi, 3))
        rates_cmd, dt_s, thrust = rng.normal(0.0, 2.0, 3), rng.uniform(1e-3, 0.05), rng.uniform(5.0, 15.0)
        got_x, got_q = kernel.look_ahead(x, q_ref, dt_s, thrust, rates_cmd, kernel.pack_params(params))
        q_next = model.reference_after(x, q_ref, dt_s, rates_cmd, params)
        want_x = model.propagate(x[None], dt_s, thrust, rates_cmd, q_ref, q_next, params)[0]
        want_q = frames.quat_normalize(frames.quat_mul(q_next, frames.quat_exp(want_x[ATT])))
        assert np.all(np.abs(got_x - want_x) <= 1e-12 * (np.abs(want_x) + 1e-3))
        np.testing.assert_allclose(got_q, want_q, rtol=0.0, atol=1e-14)


def test_lean_quaternion_helpers_are_frames(cfg):
    rng = np.random.default_rng(8)
    for _ in range(50):
        q_ref = frames.quat_normalize(rng.normal(size=4))
        q = frames.quat_normalize(rng.normal(size=4))
        dtheta = rng.normal(0.0, 0.5, 3) * rng.choice([0.0, 1e-12, 1.0])
        np.testing.assert_allclose(model.attitude_error_f(*q_ref, *q),
                                   frames.quat_log(frames.quat_mul(frames.quat_conj(q_ref), q)), atol=1e-14)
        np.testing.assert_allclose(model.fold_attitude(q_ref, dtheta),
                                   frames.quat_normalize(frames.quat_mul(q_ref, frames.quat_exp(dtheta))),
                                   atol=1e-15)
        # compiled, the same functions give the same bits
        assert kernel._attitude_error(*q_ref, *q) == model.attitude_error_f(*q_ref, *q)
        assert kernel._fold(*q_ref, *dtheta) == model.fold_attitude_f(*q_ref, *dtheta)


def test_the_compiled_pose_update_and_health_are_the_generic_ones(cfg):
    """ForceEstimator's one-call pose update (measurement, update, reset) and health check against
    ErrorStateUKF's generic path on the same filter: the update to round-off, health exactly."""
    rng = np.random.default_rng(11)
    fast = ForceEstimator(cfg.vehicle, cfg.estimator)
    fast.initialize(Pose(0.0, np.array([0.1, -0.2, -1.0]), frames.quat_normalize(rng.normal(size=4))))
    for i in range(1, 40):
        t = 0.005 * i
        fast.predict(t, 9.0 + rng.normal(), rng.normal(0.0, 0.3, 3))
        pose = Pose(t, rng.normal(0.0, 0.05, 3) + [0.1, -0.2, -1.0],
                    frames.quat_normalize(fast._q_ref + rng.normal(0.0, 0.02, 4)))
        x0, P0, q0 = fast._x.copy(), fast._P.copy(), fast._q_ref.copy()
        generic = ErrorStateUKF._update_pose(fast, pose)  # the base class's measurement, moments and reset
        want = fast._x.copy(), fast._P.copy(), fast._q_ref.copy()
        fast._x, fast._P, fast._q_ref = x0, P0, q0
        got = fast._update_pose(pose)
        np.testing.assert_allclose(got.innovation, generic.innovation, rtol=0.0, atol=1e-15)
        assert got.nis == pytest.approx(generic.nis, rel=1e-12)
        for a, b in zip((fast._x, fast._P, fast._q_ref), want):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)
        assert fast._health()[0] and fast._health()[0] == ErrorStateUKF._health(fast)[0]
        np.testing.assert_array_equal(fast._health()[1], ErrorStateUKF._health(fast)[1])
    for broken in (lambda P: P.__setitem__((3, 3), -1e-9), lambda P: P.__setitem__((13, 13), 101.0),
                   lambda P: P.__setitem__((0, 17), np.nan)):
        P = fast._P.copy()
        broken(fast._P)
        assert not fast._health()[0] and not ErrorStateUKF._health(fast)[0]
        fast._P = P
    fast._x[4] = np.inf
    assert not fast._health()[0] and not ErrorStateUKF._health(fast)[0]


@pytest.mark.parametrize("k_dt", [0.0, 1e-9, 1e-4, 9.99e-4, 1e-3, 0.02, 0.7, 8.0])
def test_drag_step_is_the_exact_solution(k_dt):
    """drag_factors against the matrix exponential of d/dt (p, v, a) = (v, a − k v, 0), around
    the switch from the series to the closed form (k dt = 1e-3) and at k = 0 (exactly dt, dt²/2)."""
    dt_s, mass_kg = 0.01, 1.3
    drag = np.array([k_dt / dt_s * mass_kg] * 3)
    decay, phi1, phi2 = drag_factors(dt_s, drag, mass_kg)
    k = k_dt / dt_s
    step = expm(np.array([[0.0, 1.0, 0.0], [0.0, -k, 1.0], [0.0, 0.0, 0.0]]) * dt_s)
    for got, want in ((decay[0], step[1, 1]), (phi1[0], step[0, 1]), (phi1[0], step[1, 2]), (phi2[0], step[0, 2])):
        assert got == pytest.approx(want, rel=1e-12, abs=0.0)
    if k_dt == 0.0:
        assert (decay[0], phi1[0], phi2[0]) == (1.0, dt_s, 0.5 * dt_s * dt_s)


def test_new_model_parameters_rebuild_the_cached_dt_terms(cfg):
    """set_drag / set_rate_time_constants after the caches hold a dt: the next step uses the new ones."""
    fast, stock = _pair(cfg)
    for k in range(1, 4):
        for f in (fast, stock):
            f.predict(0.01 * k, frames.GRAVITY_M_S2 + 0.5, np.array([0.2, -0.1, 0.5]))
        if k == 1:
            for f in (fast, stock):
                f.set_drag(DRAG_NS_PER_M)
                f.set_rate_time_constants(RATE_T2_FRD_S)
        _assert_moments_equal(fast._x, fast._P, stock._x, stock._P)
    np.testing.assert_array_equal(fast.params.drag_ns_per_m, DRAG_NS_PER_M)
    with pytest.raises(ValueError, match="drag"):
        fast.set_drag([0.1, -0.1, 0.0])
    with pytest.raises(ValueError, match="rate_time_constant"):
        fast.set_rate_time_constants(0.0)
    np.testing.assert_array_equal(fast.params.rate_time_constant_s, RATE_T2_FRD_S)  # a refused value changes nothing


@pytest.mark.parametrize("dt_s", [1e-4, 0.01, 0.1, 1.0])
def test_process_noise_terms_give_process_noise(cfg, dt_s):
    t = model.process_noise_terms(cfg.estimator)
    np.testing.assert_allclose(t[0] * dt_s + t[1] * dt_s**2 + t[2] * dt_s**3,
                               model.process_noise(dt_s, cfg.estimator), rtol=1e-14, atol=0.0)


def test_negative_weights_take_the_general_unscented_transform(cfg):
    """alpha = 0.5 makes W0 negative (filterpy's weights as they come): the flight still equals
    StockUKF's, with the accelerometer's update too."""
    e = dataclasses.replace(cfg.estimator, sigma_alpha=0.5)
    fast, stock = _pair(cfg, e)
    assert fast._wm[0] < 0.0
    rng = np.random.default_rng(3)
    vehicle = Quadrotor.from_config(cfg.vehicle)
    vehicle.q_frd_to_ned = fast.state().q_frd_to_ned
    vehicle.force_ned_n = np.array([0.3, -0.2, 0.5])
    t_s = 0.0
    for _ in range(60):
        t_s += 0.01
        thrust, rates = frames.GRAVITY_M_S2 + rng.normal(0.0, 0.5), rng.normal(0.0, 0.3, 3)
        vehicle.step(0.005, thrust, rates, substeps=1)
        sample = vehicle.imu(t_s - 0.005, rng, 0.3)
        vehicle.step(0.005, thrust, rates, substeps=1)
        pose = vehicle.pose(t_s, rng, 5e-4, 0.002)
        for f in (fast, stock):
            f.predict(sample.t_s, thrust, rates)
            f.update_imu(sample)
            f.predict(t_s, thrust, rates)
            f.update(pose)
        a, b = fast.state(), stock.state()
        x_a = np.concatenate((a.position_ned_m, a.velocity_ned_m_s, a.force_ned_n))
        x_b = np.concatenate((b.position_ned_m, b.velocity_ned_m_s, b.force_ned_n))
        _assert_moments_equal(x_a, fast.covariance, x_b, stock.covariance)


def test_health_sees_any_non_finite_number(cfg):
    fast, _ = _pair(cfg)
    assert fast.state().healthy
    fast._P[0, 5] = fast._P[5, 0] = 1e308  # finite off the diagonal: still healthy
    assert fast.state().healthy
    fast._P[0, 5] = np.inf
    assert not fast.state().healthy
    fast._P[0, 5] = fast._P[5, 0] = 0.0
    assert fast.state().healthy
    fast._q_ref[1] = np.nan
    assert not fast.state().healthy


def test_the_compiled_steps_take_what_callers_pass_and_never_compile_again(cfg):
    """Integers, lists, read-only arrays at the estimator's API reach the kernels as the float64
    arrays of their one signature each (numba would refuse anything else, not compile anew)."""
    fast, stock = _pair(cfg)
    readonly = np.array([0.1, -0.2, -9.6])
    readonly.flags.writeable = False
    for f in (fast, stock):
        f.predict(1, 10, [0, 0, 1])  # ints and a list
        f.update_imu(ImuSample(1, readonly))
        f.update(Pose(1, [0, 0, 0], (1, 0, 0, 0)))
        f.predicted(1.01, 9, (0, 0, 0))
    _assert_moments_equal(fast._x, fast._P, stock._x, stock._P)
    for step in (kernel.predict, kernel.update_pose, kernel.update_imu, kernel.look_ahead):
        assert len(step.signatures) == 1
    with pytest.raises(TypeError):
        kernel.update_pose(fast._x.astype(np.float32), fast._P, np.zeros(6), np.eye(6))
