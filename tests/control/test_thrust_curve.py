import pytest

from groundstation.frames import GRAVITY_M_S2
from groundstation.identification.thrust_curve import ThrustCurve, signal_of, thrust_of


@pytest.mark.parametrize("k", [0.0, 0.3, 0.7, 1.0])
def test_px4_inversion_round_trips(k):
    for u in (0.0, 0.1, 0.45, 0.8, 1.0):
        assert thrust_of(signal_of(u, k), k) == pytest.approx(u, abs=1e-12)


def test_a_right_thr_mdl_fac_is_linear():
    c = ThrustCurve(0.5, px4_factor=0.7)
    assert c.linear
    assert c.accel_m_s2(0.5) == pytest.approx(GRAVITY_M_S2)
    assert c.accel_m_s2(0.6) == pytest.approx(GRAVITY_M_S2 * 1.2)
    assert c.command(GRAVITY_M_S2 * 0.8) == pytest.approx(0.4)


def test_quadratic_motors_behind_a_linear_px4_model():
    """THR_MDL_FAC 0 on ω² motors: thrust goes with u², so near hover the gain is twice the linear one."""
    c = ThrustCurve(0.6, px4_factor=0.0, motor_factor=1.0)
    assert c.accel_m_s2(0.6) == pytest.approx(GRAVITY_M_S2)
    assert c.accel_m_s2(0.3) == pytest.approx(GRAVITY_M_S2 / 4)
    assert c.gain_m_s2(0.6) == pytest.approx(2 * GRAVITY_M_S2 / 0.6, rel=1e-6)
    for a in (2.0, 9.0, 14.0):
        assert c.accel_m_s2(c.command(a)) == pytest.approx(a, rel=1e-9)


def test_hover_for_rescales_through_a_measured_point():
    c = ThrustCurve(0.5, px4_factor=0.0, motor_factor=0.8)
    hover = c.hover_for(0.55, 0.95 * GRAVITY_M_S2)  # at 0.55 it only just held 95 % of g
    c.set_hover(hover)
    assert c.accel_m_s2(0.55) == pytest.approx(0.95 * GRAVITY_M_S2, rel=1e-9)
    assert hover > 0.55
