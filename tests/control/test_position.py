import math

import numpy as np
import pytest

from groundstation import config, frames
from groundstation.control.position import PositionController, Reference

CFG = config.load()


def ref(p=(0, 0, -1), v=(0, 0, 0), a=(0, 0, 0), yaw=0.0):
    return Reference(np.array(p, float), np.array(v, float), np.array(a, float), yaw)


def test_hover_needs_g_and_no_rates():
    ctl = PositionController(CFG.controller)
    q = frames.quat_from_euler(0, 0, 0.7)
    out = ctl.update(ref(yaw=0.7), np.array([0, 0, -1.0]), np.zeros(3), q, np.zeros(3), 1.0)
    assert out.thrust_m_s2 == pytest.approx(frames.GRAVITY_M_S2)
    np.testing.assert_allclose(out.rates_frd_rad_s, 0.0, atol=1e-12)


def test_position_error_north_pitches_nose_down():
    ctl = PositionController(CFG.controller)
    out = ctl.update(ref(p=(1, 0, -1)), np.array([0, 0, -1.0]), np.zeros(3), frames.quat_from_euler(0, 0, 0),
                     np.zeros(3), 1.0)
    # to accelerate north (x) in FRD the vehicle pitches nose down: negative pitch rate
    assert out.rates_frd_rad_s[1] < 0
    assert abs(out.rates_frd_rad_s[0]) < 1e-9


def test_tilt_is_limited():
    ctl = PositionController(CFG.controller)
    out = ctl.update(ref(p=(100, 50, -1)), np.array([0, 0, -1.0]), np.zeros(3), frames.quat_from_euler(0, 0, 0),
                     np.zeros(3), 1.0)
    assert math.degrees(out.tilt_rad) == pytest.approx(CFG.controller.max_tilt_deg, abs=1e-6)
    assert np.all(np.abs(out.rates_frd_rad_s) <= np.array(CFG.controller.max_body_rate_rad_s) + 1e-12)


def test_force_compensation_cancels_the_push():
    ctl = PositionController(CFG.controller)
    q = frames.quat_from_euler(0, 0, 0)
    push = np.array([0.0, 0.0, -1.0])  # 1 N upwards
    out = ctl.update(ref(), np.array([0, 0, -1.0]), np.zeros(3), q, push, 2.0)
    assert out.thrust_m_s2 == pytest.approx(frames.GRAVITY_M_S2 - 0.5)


def test_yaw_error_commands_yaw_rate_with_yaw_gain():
    ctl = PositionController(CFG.controller)
    out = ctl.update(ref(yaw=0.2), np.array([0, 0, -1.0]), np.zeros(3), frames.quat_from_euler(0, 0, 0),
                     np.zeros(3), 1.0)
    assert out.rates_frd_rad_s[2] == pytest.approx(0.2 / CFG.controller.yaw_time_constant_s, rel=1e-6)


def test_yaw_across_pi_takes_the_short_way():
    ctl = PositionController(CFG.controller)
    out = ctl.update(ref(yaw=-math.pi + 0.05), np.array([0, 0, -1.0]), np.zeros(3),
                     frames.quat_from_euler(0, 0, math.pi - 0.05), np.zeros(3), 1.0)
    assert out.rates_frd_rad_s[2] == pytest.approx(0.1 / CFG.controller.yaw_time_constant_s, rel=1e-6)
