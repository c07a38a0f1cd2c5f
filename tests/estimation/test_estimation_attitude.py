"""Attitude on the manifold: continuous yaw through ±π and 90° roll or pitch (Euler's gimbal lock)."""

import numpy as np
import pytest

from groundstation import frames
from groundstation.estimation import ForceEstimator
from quadrotor_truth import Quadrotor, attitude_error_deg, fly


def _start(cfg, rng, q=np.array([1.0, 0.0, 0.0, 0.0])):
    vehicle = Quadrotor.from_config(cfg.vehicle)
    vehicle.q_frd_to_ned = q
    est = ForceEstimator(cfg.vehicle, cfg.estimator)
    est.initialize(vehicle.pose(0.0, rng, 0.0005, np.deg2rad(0.1)))
    return vehicle, est


def test_yaw_spinning_through_pi_is_tracked_without_jumps(cfg):
    rng = np.random.default_rng(1)
    vehicle, est = _start(cfg, rng, frames.quat_from_euler(0.0, 0.0, 3.0))
    yaw_rate = 2.5  # rad/s: the yaw passes ±π about every 2.5 s
    rows = [(attitude_error_deg(v.q_frd_to_ned, s.q_frd_to_ned), frames.yaw_of(v.q_frd_to_ned), s.q_frd_to_ned)
            for _, v, s in fly(est, vehicle, 6.0, lambda t, v: (frames.GRAVITY_M_S2, np.array([0.0, 0.0, yaw_rate])), rng)]
    errors, yaws, q_est = map(np.array, zip(*rows))
    assert np.count_nonzero(np.abs(np.diff(yaws)) > np.pi) >= 2  # the truth wrapped at ±π twice
    assert errors.max() < 1.0
    turn_per_tick_deg = [attitude_error_deg(a, b) for a, b in zip(q_est[:-1], q_est[1:])]
    assert np.abs(np.array(turn_per_tick_deg[50:]) - np.rad2deg(yaw_rate * 0.01)).max() < 0.3  # no jumps
    assert np.linalg.norm(est.state().position_ned_m - vehicle.position_ned_m) < 0.005

@pytest.mark.parametrize("axis", [0, 1], ids=["roll", "pitch"])
def test_ninety_degree_tilt_is_tracked(cfg, axis):
    rng = np.random.default_rng(2 + axis)
    vehicle, est = _start(cfg, rng)
    target = np.zeros(3)
    target[axis] = np.pi / 2
    q_target = frames.quat_exp(target)

    def tilt_to_target(t_s, v):
        error_frd = frames.quat_log(frames.quat_mul(frames.quat_conj(v.q_frd_to_ned), q_target))
        return frames.GRAVITY_M_S2, np.clip(error_frd / 0.15, -4.0, 4.0)

    rows = [(attitude_error_deg(v.q_frd_to_ned, s.q_frd_to_ned), attitude_error_deg(q_target, v.q_frd_to_ned))
            for _, v, s in fly(est, vehicle, 2.0, tilt_to_target, rng)]
    errors, off_target = map(np.array, zip(*rows))
    assert off_target[-1] < 0.5  # the truth really sits at 90°
    assert errors.max() < 1.0
    assert est.state().healthy
