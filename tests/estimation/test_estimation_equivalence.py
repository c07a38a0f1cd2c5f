"""ForceEstimator (batched) against StockUKF (filterpy's UnscentedKalmanFilter, per sigma point)."""

import numpy as np
import pytest

from groundstation import frames
from groundstation.estimation import ForceEstimator, StockUKF
from groundstation.estimation.layout import ATT
from quadrotor_truth import DRAG_NS_PER_M, RATE_T2_FRD_S, Quadrotor

RTOL = 1e-9


def _assert_same(fast, stock):
    a, b = fast.state(), stock.state()
    P_a, P_b = fast.covariance, stock.covariance
    sigma = np.sqrt(np.diag(P_b))
    # means relative to their size (floored at 1e-3), covariances relative to σ_i σ_j, so metres,
    # radians and newtons all count alike
    for name in ("position_ned_m", "velocity_ned_m_s", "rates_frd_rad_s", "force_ned_n", "torque_frd_nm"):
        va, vb = getattr(a, name), getattr(b, name)
        assert np.all(np.abs(va - vb) <= RTOL * (np.abs(vb) + 1e-3)), name
    assert np.all(np.abs(a.q_frd_to_ned - b.q_frd_to_ned) <= RTOL)
    assert np.max(np.abs(P_a - P_b) / np.outer(sigma, sigma)) <= RTOL


@pytest.mark.parametrize("vehicle_model", ["default", "drag+T2", "drag+T2, IMU"])
def test_batched_filter_matches_filterpy_reference(cfg, vehicle_model):
    """Irregular steps, turning through ±π; "drag+T2": a vehicle with rotor drag and per-axis rate
    loops, which both filters are told about at run time, some way into the flight; "IMU": an
    accelerometer sample (0.3 m/s² noise) fused somewhere between every two poses."""
    rng = np.random.default_rng(11)
    vehicle = Quadrotor.from_config(cfg.vehicle)
    imu = "IMU" in vehicle_model
    if "drag+T2" in vehicle_model:
        vehicle.drag_ns_per_m, vehicle.rate_time_constant_s = DRAG_NS_PER_M, RATE_T2_FRD_S
    fast, stock = ForceEstimator(cfg.vehicle, cfg.estimator), StockUKF(cfg.vehicle, cfg.estimator)
    first = vehicle.pose(0.0, rng, 1e-3, 0.01)
    fast.initialize(first)
    stock.initialize(first)
    t_s, yaw_turned_rad = 0.0, 0.0
    for k in range(210):
        dt_s = rng.uniform(0.004, 0.02)  # irregular mocap timing
        thrust = frames.GRAVITY_M_S2 + rng.normal(0.0, 2.0)
        rates = rng.normal(0.0, 1.0, 3) + np.array([0.0, 0.0, 3.0])  # keeps turning through ±π in yaw
        if k == 30 and "drag+T2" in vehicle_model:
            for f in (fast, stock):
                f.set_drag(DRAG_NS_PER_M)
                f.set_rate_time_constants(RATE_T2_FRD_S)
        if k % 40 == 0:
            vehicle.force_ned_n = rng.normal(0.0, 1.0, 3)
            vehicle.torque_frd_nm = rng.normal(0.0, 0.01, 3)
        if imu:
            share = rng.uniform(0.2, 0.8)
            vehicle.step(share * dt_s, thrust, rates, substeps=1)
            sample = vehicle.imu(t_s + share * dt_s, rng, 0.3)
            for f in (fast, stock):
                f.predict(sample.t_s, thrust, rates)
            r_fast, r_stock = fast.update_imu(sample), stock.update_imu(sample)
            np.testing.assert_allclose(r_fast.innovation, r_stock.innovation, rtol=1e-6, atol=1e-12)
            assert abs(r_fast.nis - r_stock.nis) <= 1e-6 * r_stock.nis
            _assert_same(fast, stock)
            vehicle.step((1.0 - share) * dt_s, thrust, rates, substeps=1)
        else:
            vehicle.step(dt_s, thrust, rates, substeps=1)
        t_s += dt_s
        yaw_turned_rad += 3.0 * dt_s
        for f in (fast, stock):
            f.predict(t_s, thrust, rates)
        _assert_same(fast, stock)
        pose = vehicle.pose(t_s, rng, 1e-3, 0.01)
        r_fast, r_stock = fast.update(pose), stock.update(pose)
        np.testing.assert_allclose(r_fast.innovation, r_stock.innovation, rtol=1e-6, atol=1e-12)
        assert abs(r_fast.nis - r_stock.nis) <= 1e-6 * r_stock.nis
        _assert_same(fast, stock)
        ahead_fast, ahead_stock = fast.predicted(t_s + 0.01), stock.predicted(t_s + 0.01)
        for name in ("position_ned_m", "velocity_ned_m_s", "rates_frd_rad_s", "force_ned_n", "torque_frd_nm"):
            va, vb = getattr(ahead_fast, name), getattr(ahead_stock, name)
            assert np.all(np.abs(va - vb) <= RTOL * (np.abs(vb) + 1e-3)), name
        assert np.all(np.abs(ahead_fast.q_frd_to_ned - ahead_stock.q_frd_to_ned) <= RTOL)
    assert yaw_turned_rad > 2 * np.pi  # the run crossed ±π in yaw, so every reset was exercised there
    assert np.all(fast._x[ATT] == 0.0)  # after an update the error state is folded into q_ref
