"""The vehicle's own drag and its per-axis rate loops, in the model: f̂ and τ̂ are then external only.

A vehicle unlike the default model (quadrotor_truth.DRAG_NS_PER_M, RATE_T2_FRD_S) flies between
hold points about 2 m apart (up to 1.5 m/s) while yawing back and forth; one filter is told its
drag and time constants at run time (set_drag, set_rate_time_constants), the other is not."""

import numpy as np
import pytest

from groundstation.estimation import ForceEstimator
from quadrotor_truth import DRAG_NS_PER_M, POSE_SIGMA_M, POSE_SIGMA_RAD, RATE_T2_FRD_S, Quadrotor, hover_command


def _fly_told_and_blind(cfg, drag_ns_per_m, rate_t2_frd_s, seconds=12.0, imu=False):
    """(true velocity NED m/s, f̂ NED N told, f̂ blind, τ̂ FRD N·m told, τ̂ blind) after the first
    second; with `imu` an accelerometer sample (0.3 m/s²) is fused half a tick before each pose."""
    rng = np.random.default_rng(1)
    vehicle = Quadrotor.from_config(cfg.vehicle)
    vehicle.drag_ns_per_m, vehicle.rate_time_constant_s = drag_ns_per_m, rate_t2_frd_s
    told, blind = ForceEstimator(cfg.vehicle, cfg.estimator), ForceEstimator(cfg.vehicle, cfg.estimator)
    first = vehicle.pose(0.0, rng, POSE_SIGMA_M, POSE_SIGMA_RAD)
    for est in (told, blind):
        est.initialize(first)
    told.set_drag(drag_ns_per_m)
    told.set_rate_time_constants(rate_t2_frd_s)
    rows, hold = [], np.zeros(3)
    for k in range(1, int(seconds * 100) + 1):
        t_s = 0.01 * k
        if k % 200 == 0:
            hold = np.array([1.0, -1.0, -0.5]) * (1 if (k // 200) % 2 else -1)
        thrust, rates = hover_command(vehicle, hold, yaw_rad=0.8 * np.sin(0.5 * t_s))
        if imu:  # the accelerometer feels the drag too: h has it
            vehicle.step(0.005, thrust, rates, 1)
            sample = vehicle.imu(t_s - 0.005, rng, 0.3)
            for est in (told, blind):
                est.predict(sample.t_s, thrust, rates)
                est.update_imu(sample)
            vehicle.step(0.005, thrust, rates, 1)
        else:
            vehicle.step(0.01, thrust, rates)
        pose = vehicle.pose(t_s, rng, POSE_SIGMA_M, POSE_SIGMA_RAD)
        for est in (told, blind):
            est.predict(t_s, thrust, rates)
            est.update(pose)
        if t_s > 1.0:
            a, b = told.state(), blind.state()
            rows.append((vehicle.velocity_ned_m_s, a.force_ned_n, b.force_ned_n, a.torque_frd_nm, b.torque_frd_nm))
    return tuple(np.array(col) for col in zip(*rows))


def _rms(a):
    return np.sqrt(np.mean(a**2, axis=0))


@pytest.mark.parametrize("imu", [False, True], ids=["poses", "poses+IMU"])
def test_modelled_drag_is_not_read_as_an_external_force(cfg, imu):
    velocity, f_told, f_blind, _, _ = _fly_told_and_blind(cfg, DRAG_NS_PER_M, np.full(3, 0.05), imu=imu)
    assert np.abs(velocity).max(axis=0)[:2].min() > 1.0  # it really flew at over 1 m/s
    for axis in range(3):
        blind_slope = np.polyfit(velocity[:, axis], f_blind[:, axis], 1)[0]
        told_slope = np.polyfit(velocity[:, axis], f_told[:, axis], 1)[0]
        # unmodelled, the drag is an "external" −D v (read with the filter's lag: a little less)
        assert blind_slope == pytest.approx(-DRAG_NS_PER_M[axis], rel=0.1)
        assert abs(told_slope) < 0.02 * DRAG_NS_PER_M[axis] / 0.35
    assert np.all(_rms(f_told) < 0.06)  # what is left is the filter's noise and lag
    assert np.all(_rms(f_blind) > 0.2)


def test_per_axis_rate_time_constants_leave_no_phantom_torque(cfg):
    _, f_told, f_blind, tau_told, tau_blind = _fly_told_and_blind(cfg, np.zeros(3), RATE_T2_FRD_S)
    # one T2 = 0.05 s for loops of 0.04, 0.06 and 0.25 s: every mismatch is read as a torque (yaw's most)
    assert np.all(_rms(tau_blind) > 3.0 * _rms(tau_told))
    assert _rms(tau_blind)[2] > 8.0 * _rms(tau_told)[2]
    assert np.all(_rms(tau_told) < 0.003)  # N·m, against a torque noise of 0.02 N·m/√s
    assert np.all(_rms(f_told) <= 1.05 * _rms(f_blind))  # and the force is no worse for it
