import numpy as np
import pytest

from groundstation.config import AdmittanceConfig
from groundstation.control.admittance import BRAKE_JERK_M_S3, ENTRY_JERK_M_S3, Admittance, cross_axis_weights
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


def adm_force(ticks: int, dt: float) -> np.ndarray:
    return np.minimum(0.3 + 3.5 * dt * np.arange(ticks), 1.0)


def _enter(vehicle_mass_kg: float, dt: float = 0.01, ticks: int = 100):
    """A push ramping 0.3 → 1 N north over 0.2 s from the threshold crossing, the position
    controller cancelling f̂/m: (what is asked of the vehicle, eq. (3)'s own acceleration) per tick."""
    adm = Admittance(CFG)
    adm.reset(np.zeros(3))
    adm.begin_interaction()
    asked, eq3 = [], []
    for k in range(ticks):
        f = np.array([adm_force(k + 1, dt)[k], 0.0, 0.0])
        eq3.append((f[0] - 0.5 * adm.velocity_ned_m_s[0]) / 0.5)
        adm.admit(dt, f, HOLD, f / vehicle_mass_kg)
        asked.append(adm.accel_ned_m_s2[0] - f[0] / vehicle_mass_kg)
    return np.array(asked), np.array(eq3), adm


def test_entering_reaches_eq3_at_a_bounded_jerk_of_what_the_vehicle_is_asked():
    dt = 0.01
    asked, eq3, adm = _enter(1.0, dt)
    before = -0.3 / 1.0  # holding, it was cancelling the 0.3 N
    steps = np.abs(np.diff(np.concatenate([[before], asked])))
    assert steps.max() <= ENTRY_JERK_M_S3 * dt * (1 + 1e-9)
    assert steps.max() > 0.9 * ENTRY_JERK_M_S3 * dt  # and it does not dawdle
    off = np.abs(asked + adm_force(len(asked), dt) - eq3)  # the reference's acceleration against eq. (3)'s
    caught = np.flatnonzero(off < 1e-9)
    assert caught.size and 0.3 < caught[0] * dt < 0.8  # then eq. (3) itself, from about half a second
    assert np.all(off[caught[0]:] < 1e-9)


def test_a_vehicle_lighter_than_m_turns_with_the_push_at_once():
    # 0.25 kg against M = 0.5: eq. (3) asks it to lean into the growing push, which is the push's
    # own demand; the entry's smoothing must not hold that back (it would overshoot eq. (3))
    asked, eq3, _ = _enter(0.25)
    off = np.abs(asked + adm_force(len(asked), 0.01) / 0.25 - eq3)
    assert np.all(off[10:] < 1e-9)  # eq. (3) itself within 0.1 s (a 1 kg vehicle: about 0.35 s)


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
