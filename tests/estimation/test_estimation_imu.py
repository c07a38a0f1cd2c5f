"""Accelerometer fusion: the measurement model against the truth, the queue's time-order contract,
and what fusing buys (a 1 N step and the hover noise, force_response.py)."""

import dataclasses

import numpy as np
import pytest

from groundstation import config, frames
from groundstation.estimation import ForceEstimator, ImuQueue, ImuSample, accel, model
from groundstation.estimation.imu import merged
from groundstation.estimation.layout import ATT, FORCE, N_STATE, VEL
from force_response import hover_noise, step_response
from quadrotor_truth import DRAG_NS_PER_M, Quadrotor, hover_command

# force_noise_n_per_sqrt_s with fusion for today's hover noise (config/default.toml's comment)
FUSED_FORCE_NOISE = 0.27


def test_the_truths_accelerometer_is_the_measurement_model(cfg):
    """h at the true state (δθ = 0 about the true attitude, the true motor thrust) is what the RK4
    truth's own v̇ gives: Rᵀ(v̇ − g e3), tilted, moving, pushed and with drag."""
    rng = np.random.default_rng(2)
    vehicle = Quadrotor.from_config(cfg.vehicle)
    vehicle.drag_ns_per_m = DRAG_NS_PER_M
    params = model.ModelParams.from_config(cfg.vehicle).with_drag(DRAG_NS_PER_M)
    for _ in range(5):
        vehicle.q_frd_to_ned = frames.quat_from_euler(*rng.uniform(-0.6, 0.6, 2), rng.uniform(-np.pi, np.pi))
        vehicle.velocity_ned_m_s = rng.normal(0.0, 1.5, 3)
        vehicle.force_ned_n = rng.normal(0.0, 1.0, 3)
        vehicle.thrust_m_s2 = rng.uniform(6.0, 14.0)
        x = np.zeros(N_STATE)
        x[VEL], x[FORCE] = vehicle.velocity_ned_m_s, vehicle.force_ned_n
        h = accel.measure(x, vehicle.q_frd_to_ned, vehicle.thrust_m_s2, params)
        np.testing.assert_allclose(h, vehicle.specific_force_frd_m_s2(), rtol=0.0, atol=1e-12)
    level = Quadrotor.from_config(cfg.vehicle)  # at rest in hover it reads −g along body z
    np.testing.assert_allclose(level.specific_force_frd_m_s2(), [0.0, 0.0, -frames.GRAVITY_M_S2], atol=1e-12)


def _sample(t_s):
    return ImuSample(t_s, np.array([0.0, 0.0, -frames.GRAVITY_M_S2]))


def test_queue_hands_samples_over_in_time_order_and_counts_the_late_ones(cfg):
    on = dataclasses.replace(cfg.estimator, imu_fusion=True)
    queue = ImuQueue(on)
    for t_s in (1.003, 1.001, 1.012, 1.007, 0.995):  # out of order by a few ms
        queue.push(_sample(t_s))
    # a pose at 1.010 s, the filter at 1.000 s: 0.995 s can no longer be fused
    assert [s.t_s for s in queue.due(1.010, 1.000)] == [1.001, 1.003, 1.007]
    assert queue.late == 1 and len(queue) == 1
    queue.push(_sample(1.009))  # arrived after the pose at 1.010 s was fused: late
    assert [s.t_s for s in queue.due(1.020, 1.010)] == [1.012]
    assert queue.late == 2 and len(queue) == 0
    queue.push(_sample(1.020))  # at the filter's time exactly: still fusable (predict by 0 s)
    assert [s.t_s for s in queue.due(1.030, 1.020)] == [1.020]
    queue.push(_sample(2.0))
    assert queue.due(2.0, None) == [] and queue.late == 3  # nothing to fuse into before initialize()


def test_queue_is_bounded_and_keeps_nothing_with_fusion_off(cfg):
    queue = ImuQueue(dataclasses.replace(cfg.estimator, imu_fusion=True), capacity=4)
    for k in range(6):
        queue.push(_sample(0.01 * k))
    assert len(queue) == 4 and queue.overflow == 2
    assert [s.t_s for s in queue.due(1.0, 0.0)] == [0.02, 0.03, 0.04, 0.05]
    off = ImuQueue(dataclasses.replace(cfg.estimator, imu_fusion=False))
    off.push(_sample(0.0))
    assert len(off) == 0 and off.due(1.0, 0.0) == []


def test_back_to_back_samples_are_merged_into_their_mean_at_their_mean_time():
    a = ImuSample(1.000, np.array([0.2, -0.1, -9.7]))
    b = ImuSample(1.005, np.array([0.4, 0.1, -9.9]))
    c = ImuSample(1.011, np.array([1.0, 1.0, -9.0]))  # farther than the span from b's group
    one, two = merged([a, b, c], 0.0055)
    assert one.t_s == pytest.approx(1.0025) and one.specific_force_frd_m_s2 == pytest.approx([0.3, 0.0, -9.8])
    assert two is c  # alone in its group: handed over as it came
    assert [s.t_s for s in merged([a, b, c], 0.001)] == [1.000, 1.005, 1.011]
    assert merged([], 0.0055) == []


def test_the_mean_of_two_samples_has_the_noise_of_one_over_their_joint_interval():
    """Why merging loses nothing the UKF would use: white noise of density N read over 5 ms has
    σ = N/√0.005; the mean of two such back-to-back reads has the σ of one 10 ms read."""
    rng = np.random.default_rng(3)
    density = 2e-3
    reads = density / np.sqrt(0.005) * rng.standard_normal((40000, 3))
    samples = [ImuSample(0.005 * k, reads[k]) for k in range(len(reads))]
    means = np.array([s.specific_force_frd_m_s2 for s in merged(samples, 0.0055)])
    assert len(means) == len(samples) // 2
    assert means.std(axis=0) == pytest.approx([density / np.sqrt(0.010)] * 3, rel=0.02)


def test_update_imu_contract(cfg):
    vehicle = Quadrotor.from_config(cfg.vehicle)
    rng = np.random.default_rng(0)
    est = ForceEstimator(cfg.vehicle, cfg.estimator)
    est.initialize(vehicle.pose(1.0, rng, 0.0, 0.0))
    with pytest.raises(ValueError, match="predict"):  # no thrust input yet for c
        est.update_imu(_sample(1.0))
    est.predict(1.01, frames.GRAVITY_M_S2, np.zeros(3))
    with pytest.raises(ValueError, match="filter is at"):
        est.update_imu(_sample(1.005))
    assert np.isnan(est.state().imu_nis)
    result = est.update_imu(_sample(1.01))
    assert result.innovation.shape == (3,) and result.nis == est.state().imu_nis >= 0.0
    assert est._x[ATT].tolist() == [0.0, 0.0, 0.0]  # folded into the attitude reference, as after a pose
    est.set_accel_noise([0.1, 0.2, 0.4])
    np.testing.assert_allclose(est._R_imu, np.diag([0.01, 0.04, 0.16]))
    with pytest.raises(ValueError, match="accel noise"):
        est.set_accel_noise(0.0)
    est._P[:] = -np.eye(N_STATE)  # a diverged filter: reported, not raised
    bad = est.update_imu(_sample(1.01))
    assert np.isnan(bad.nis) and np.all(np.isnan(bad.innovation)) and not est.state().healthy


def test_a_residual_accelerometer_bias_is_a_constant_force_offset(cfg):
    """b in body FRD reads as a constant f̂ between the poses' 0 and the accelerometer's m R b
    (what the hover calibration takes out), and does not drift; the position stays put."""
    rng = np.random.default_rng(0)
    vehicle = Quadrotor.from_config(cfg.vehicle)
    vehicle.q_frd_to_ned = frames.quat_from_euler(0.0, 0.0, 0.7)
    est = ForceEstimator(cfg.vehicle, dataclasses.replace(cfg.estimator, imu_fusion=True))
    est.initialize(vehicle.pose(0.0, rng, 0.0, 0.0))
    bias = np.array([0.05, -0.03, 0.1])
    seen = []
    for k in range(1, 801):
        t_s = 0.01 * k
        thrust, rates = hover_command(vehicle, np.zeros(3), 0.7)
        vehicle.step(0.005, thrust, rates, 1)
        est.predict(t_s - 0.005, thrust, rates)
        ideal = vehicle.imu(t_s - 0.005, rng, 0.0)
        est.update_imu(ImuSample(ideal.t_s, ideal.specific_force_frd_m_s2 + bias))
        vehicle.step(0.005, thrust, rates, 1)
        est.predict(t_s, thrust, rates)
        est.update(vehicle.pose(t_s, rng, 0.0, 0.0))
        if k in (400, 800):
            seen.append(est.state().force_ned_n)
    felt = cfg.vehicle.mass_kg * frames.rotate(vehicle.q_frd_to_ned, bias)
    np.testing.assert_allclose(seen[0], seen[1], atol=1e-4)  # constant from 4 s on
    share = seen[1] @ felt / (felt @ felt)
    assert 0.3 < share < 0.7
    assert np.linalg.norm(seen[1] - share * felt) < 0.1 * np.linalg.norm(felt)  # along m R b
    assert np.linalg.norm(est.state().position_ned_m - vehicle.position_ned_m) < 0.001


@pytest.fixture(scope="module")
def responses(cfg):
    """{(imu, force noise): (step response, (hover RMS, max))} at the tests' accelerometer noise."""
    out = {}
    for imu, q in ((False, cfg.estimator.force_noise_n_per_sqrt_s), (True, cfg.estimator.force_noise_n_per_sqrt_s),
                   (True, FUSED_FORCE_NOISE)):
        e = dataclasses.replace(cfg.estimator, force_noise_n_per_sqrt_s=q)
        out[imu, q] = step_response(cfg.vehicle, e, imu), hover_noise(cfg.vehicle, e, imu)
    return out


def test_without_fusion_the_step_and_noise_are_the_documented_ones(cfg, responses):
    step, (rms, peak) = responses[False, cfg.estimator.force_noise_n_per_sqrt_s]
    assert step.at_100ms == pytest.approx(0.44, abs=0.02)  # config/default.toml's numbers
    assert step.lag_s == pytest.approx(0.105, abs=0.01)  # the ~0.1 s the felt damping loses to
    assert rms == pytest.approx(0.08, abs=0.005) and peak < 0.25


def test_fusion_at_the_same_tuning_is_faster_and_somewhat_noisier(cfg, responses):
    q = cfg.estimator.force_noise_n_per_sqrt_s
    (plain, (rms_plain, _)), (fused, (rms_fused, _)) = responses[False, q], responses[True, q]
    assert fused.lag_s < 0.75 * plain.lag_s
    assert fused.t10_s < 0.5 * plain.t10_s and fused.t50_s < 0.7 * plain.t50_s and fused.t90_s < plain.t90_s
    assert fused.at_100ms > 0.65
    assert rms_plain < rms_fused < 1.3 * rms_plain  # the accelerometer's noise is in f̂ too


def test_fusion_retuned_to_the_same_noise_is_faster(cfg, responses):
    """At FUSED_FORCE_NOISE fusion holds the hover noise at or below today's, and the estimate is
    still faster: lag, 50 % and 90 % times, f̂ after 0.1 s (its 10-90 % rise is longer, because
    the 10 % comes so much earlier: the response loses the pose-only filter's dead time)."""
    (plain, (rms_plain, peak_plain)) = responses[False, cfg.estimator.force_noise_n_per_sqrt_s]
    (fused, (rms_fused, peak_fused)) = responses[True, FUSED_FORCE_NOISE]
    assert rms_fused <= rms_plain and peak_fused <= 1.02 * peak_plain
    assert fused.lag_s < 0.85 * plain.lag_s
    assert fused.t50_s < 0.8 * plain.t50_s and fused.t90_s < plain.t90_s
    assert fused.at_100ms > plain.at_100ms + 0.1


@pytest.mark.parametrize("mocap_hz, offsets_s, predicts_per_pose", [
    (100.0, (-0.0075, -0.0025), 1),  # both samples since the last pose: one mean, fused at the pose
    (50.0, (-0.0120, -0.0070), 1),  # a pair astride pose − IMU_AT_POSE_S: merged first, one mean at the pose
    (50.0, (-0.0175, -0.0125, -0.0075, -0.0025), 2),  # two pairs: the older one has its own predict
])
def test_each_pose_costs_one_predict_per_merged_group_of_imu_samples(mocap_hz, offsets_s, predicts_per_pose):
    """HIGHRES_IMU at 200 Hz between the poses: the ControlLoop merges back-to-back samples before
    it decides which are fused at the pose's own predict, so a pair costs one UKF predict at most."""
    from groundstation.loop import ControlLoop
    from groundstation.types import LandedState, Pose, VehicleStatus

    loop = ControlLoop(config.load())
    vehicle = VehicleStatus(connected=True, landed_state=LandedState.ON_GROUND)
    calls = []
    predict = loop.estimator.predict
    loop.estimator.predict = lambda t_s, *a: (calls.append(t_s), predict(t_s, *a))[1]
    period = 1.0 / mocap_hz
    level = np.array([1.0, 0.0, 0.0, 0.0])
    for k in range(1, 21):
        t = 1.0 + k * period
        for off in offsets_s:
            loop.on_imu(ImuSample(t + off, np.array([0.0, 0.0, -frames.GRAVITY_M_S2])))
        calls.clear()
        loop.step(Pose(t, np.zeros(3), level, "quad1", t), t + 0.001, vehicle)
        if k > 1:  # the first pose initializes the filter
            assert len(calls) == predicts_per_pose, (k, calls)
            assert calls[-1] == pytest.approx(t)
    assert loop.imu.late == len(offsets_s)  # only the first pose's: before the filter was initialized
