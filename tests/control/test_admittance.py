import numpy as np
import pytest

from groundstation.config import AdmittanceConfig
from groundstation.control.admittance import Admittance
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
    x0, v0 = adm.position_ned_m.copy(), adm.velocity_ned_m_s.copy()
    steps = 0
    prev = x0.copy()
    while not adm.brake(0.01):
        assert np.linalg.norm(adm.position_ned_m - prev) < 0.05  # no jump
        prev = adm.position_ned_m.copy()
        steps += 1
    # exponential stop: travels v0 * brake_time further, within a few time constants
    assert adm.position_ned_m[0] - x0[0] == pytest.approx(v0[0] * 0.3, rel=0.05)
    assert steps * 0.01 < 8 * 0.3


def test_floor_is_a_soft_stop():
    adm = Admittance(CFG)
    adm.reset(np.array([0.0, 0.0, -0.5]))
    for _ in range(300):
        adm.admit(0.01, np.array([0.0, 0.0, 2.0]), HOLD)  # pushed down, NED +z
        adm.limit_floor(-0.3)
        assert adm.position_ned_m[2] <= -0.3 + 1e-12
    assert adm.velocity_ned_m_s[2] <= 0.0 or adm.position_ned_m[2] < -0.3
