import numpy as np
import pytest

from groundstation.config import AdmittanceConfig
from groundstation.control.admittance import BRAKE_ACCEL_MAX_M_S2, BRAKE_JERK_M_S3, Admittance
from groundstation.control.position import Reference

CFG = AdmittanceConfig(mass_kg=(0.5, 0.5, 0.5), damping_ns_per_m=(0.5, 0.5, 0.5),
                       stiffness_n_per_m=(0.0, 0.0, 0.0), brake_time_s=0.3)
HOLD = Reference(np.zeros(3), np.zeros(3), np.zeros(3), 0.0)


def test_constant_force_follows_mass_damper_solution():
    adm = Admittance(CFG)
    adm.reset(np.zeros(3))
    dt, f = 0.001, np.array([1.0, 0.0, -0.5])
    for _ in range(2000):
        adm.admit(dt, f, HOLD)
    t, m, d = 2.0, 0.5, 0.5
    v_exact = f / d * (1 - np.exp(-d * t / m))
    x_exact = f / d * (t - m / d * (1 - np.exp(-d * t / m)))
    np.testing.assert_allclose(adm.velocity_ned_m_s, v_exact, rtol=2e-3)
    np.testing.assert_allclose(adm.position_ned_m, x_exact, rtol=2e-3)


def test_stiffness_pulls_back_to_desired():
    cfg = AdmittanceConfig((0.5,) * 3, (2.0,) * 3, (4.0,) * 3, 0.3)
    adm = Admittance(cfg)
    adm.reset(np.array([1.0, 0.0, 0.0]))
    for _ in range(10000):
        adm.admit(0.001, np.zeros(3), HOLD)
    assert np.linalg.norm(adm.position_ned_m) < 1e-3


def test_brake_is_continuous_and_stops():
    adm = Admittance(CFG)
    adm.reset(np.zeros(3))
    for _ in range(500):
        adm.admit(0.01, np.array([1.0, 0.0, 0.0]), HOLD)
    x0, v0 = adm.position_ned_m.copy(), float(adm.velocity_ned_m_s[0])
    prev_x, prev_v, prev_a = x0.copy(), v0, float(adm.accel_ned_m_s2[0])
    steps = 0
    while not adm.brake(0.01):
        steps += 1
        assert abs(adm.accel_ned_m_s2[0] - prev_a) <= BRAKE_JERK_M_S3 * 0.01 + 1e-12  # no jerk spike
        assert abs(adm.accel_ned_m_s2[0]) <= BRAKE_ACCEL_MAX_M_S2 + 1e-12
        assert abs(adm.velocity_ned_m_s[0] - prev_v) <= BRAKE_ACCEL_MAX_M_S2 * 0.01 + 1e-12
        assert np.linalg.norm(adm.position_ned_m - prev_x) <= abs(prev_v) * 0.01 + 1e-9
        prev_x, prev_v, prev_a = adm.position_ned_m.copy(), float(adm.velocity_ned_m_s[0]), float(adm.accel_ned_m_s2[0])
        assert steps < 1000
    travel = adm.position_ned_m[0] - x0[0]
    a_max, ramp_s = BRAKE_ACCEL_MAX_M_S2, BRAKE_ACCEL_MAX_M_S2 / BRAKE_JERK_M_S3
    assert v0 * CFG.brake_time_s * 0.5 < travel < v0**2 / (2 * a_max) + v0 * (CFG.brake_time_s + ramp_s)
    np.testing.assert_array_equal(adm.velocity_ned_m_s, 0.0)


