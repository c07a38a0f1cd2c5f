import numpy as np
import pytest

from groundstation.config import AdmittanceConfig
from groundstation.control.admittance import BRAKE_JERK_M_S3, Admittance, cross_axis_weights
from groundstation.control.position import Reference

CFG = AdmittanceConfig(mass_kg=(0.5, 0.5, 0.5), damping_ns_per_m=(0.5, 0.5, 0.5),
                       stiffness_n_per_m=(0.0, 0.0, 0.0), brake_time_s=0.3, cross_axis_ratio=0.0)  # the paper's law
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
    cfg = AdmittanceConfig((0.5,) * 3, (2.0,) * 3, (4.0,) * 3, 0.3, 0.0)
    adm = Admittance(cfg)
    adm.reset(np.array([1.0, 0.0, 0.0]))
    for _ in range(10000):
        adm.admit(0.001, np.zeros(3), HOLD)
    assert np.linalg.norm(adm.position_ned_m) < 1e-3


def test_brake_is_continuous_and_stops_without_overshoot():
    adm = Admittance(CFG)
    adm.reset(np.zeros(3))
    for _ in range(500):
        adm.admit(0.01, np.array([1.0, 0.0, 0.0]), HOLD)
    adm.admit(0.01, np.zeros(3), HOLD)  # the hand lets go: the reference is decelerating
    x0, v0, a0 = adm.position_ned_m.copy(), float(adm.velocity_ned_m_s[0]), float(adm.accel_ned_m_s2[0])
    assert v0 > 1.0 and a0 < -1.0
    prev_x, prev_v, prev_a = x0.copy(), v0, a0
    steps = 0
    while not adm.brake(0.01, HOLD):
        steps += 1
        a, v = float(adm.accel_ned_m_s2[0]), float(adm.velocity_ned_m_s[0])
        assert abs(a - prev_a) <= BRAKE_JERK_M_S3 * 0.01 * 1.01  # no jerk spike, from the first step on
        assert 0.0 <= v <= prev_v + 1e-12  # slows down monotonically and never backs up
        assert np.linalg.norm(adm.position_ned_m - prev_x) <= abs(prev_v) * 0.01 + 1e-9
        prev_x, prev_v, prev_a = adm.position_ned_m.copy(), v, a
        assert steps < 3000
    T = steps * 0.01
    assert T >= CFG.brake_time_s
    # the stop's length: ∫ v = v0 T/2 + a0 T²/12 for the cubic velocity profile
    assert adm.position_ned_m[0] - x0[0] == pytest.approx(v0 * T / 2 + a0 * T**2 / 12, rel=0.05)
    np.testing.assert_allclose(adm.velocity_ned_m_s, 0.0, atol=1e-12)
    np.testing.assert_allclose(adm.accel_ned_m_s2, 0.0, atol=1e-12)




def test_a_sideways_push_does_not_move_it_up_with_the_vertical_force_the_estimate_leaks():
    cfg = AdmittanceConfig((0.5,) * 3, (0.5,) * 3, (0.0,) * 3, 0.3, 0.15)
    adm = Admittance(cfg)
    adm.reset(np.zeros(3))
    for _ in range(200):  # 2 s of a 1 N push north-east with 0.1 N (10 %) of spurious vertical force
        adm.admit(0.01, np.array([0.8, 0.6, -0.1]), HOLD)
    assert adm.position_ned_m[2] == 0.0
    assert adm.position_ned_m[1] / adm.position_ned_m[0] == pytest.approx(0.75)  # its direction kept
    assert np.linalg.norm(adm.position_ned_m[:2]) > 1.0


@pytest.mark.parametrize("force, weights", [
    ((1.0, 0.0, -0.1), (1.0, 1.0, 0.0)),  # sideways, a 10 % vertical leak: left out
    ((0.0, 0.0, -0.8), (0.0, 0.0, 1.0)),  # straight up
    ((0.87, 0.0, -0.5), (1.0, 1.0, 1.0)),  # 30° up from the horizontal: both parts are the push
    ((0.6, 0.8, 0.0), (1.0, 1.0, 0.0)),  # every horizontal direction alike
])
def test_cross_axis_weights(force, weights):
    np.testing.assert_allclose(cross_axis_weights(np.array(force), 0.15), weights)


def test_cross_axis_weights_are_continuous_in_the_force():
    angles = np.linspace(0.0, np.pi / 2, 2001)  # a 1 N push turned from horizontal to vertical
    w = np.array([cross_axis_weights(np.array([np.cos(a), 0.0, -np.sin(a)]), 0.15) for a in angles])
    assert np.max(np.abs(np.diff(w, axis=0))) < 0.01  # no step: 0.045° apart, at most 1 % apart
    assert w[0, 2] == 0.0 and w[-1, 0] == 0.0 and np.all(w.max(axis=1) == 1.0)
