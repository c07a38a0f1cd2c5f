import math

import numpy as np
import pytest

from groundstation import config, frames
from groundstation.control.position import (PositionController, Reference, attitude_from_thrust_axis, attitude_rates,
                                          tilt_rate_feedforward)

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


def _numpy_law(cfg, ref, p, v, q, force, mass, torque_rate):
    """PositionController.update in its numpy forms (attitude_from_thrust_axis, attitude_rates,
    tilt_rate_feedforward): what the compiled law writes out in floats."""
    ctl = PositionController(cfg)
    t4, zeta = cfg.position_time_constant_s, cfg.position_damping_ratio
    a = (ref.position_ned_m - p) / t4**2
    if cfg.feedforward:
        a = a + 2.0 * zeta / t4 * (ref.velocity_ned_m_s - v) + ref.accel_ned_m_s2
    else:
        a = a - 2.0 * zeta / t4 * v
    if cfg.force_compensation:
        a = a - force / mass
    n = np.array([0.0, 0.0, frames.GRAVITY_M_S2]) - a
    n[2] = max(n[2], 0.2 * frames.GRAVITY_M_S2)
    horizontal, limit = np.hypot(n[0], n[1]), n[2] * math.tan(math.radians(cfg.max_tilt_deg))
    if horizontal > limit:
        n[:2] *= limit / horizontal
    thrust = max(float(n @ frames.body_z_ned(q)), 0.0)
    rates = attitude_rates(q, attitude_from_thrust_axis(n / np.linalg.norm(n), ref.yaw_rad), ctl.rate_gain)
    if cfg.feedforward:
        rates[2] += ref.yaw_rate_rad_s
        if ref.jerk_ned_m_s3 is not None:
            rates = rates + tilt_rate_feedforward(q, n, ref.jerk_ned_m_s3)
    if cfg.force_compensation and torque_rate is not None:
        rates = rates - torque_rate
    limits = np.broadcast_to(np.asarray(cfg.max_body_rate_rad_s, float), 3)
    return thrust, np.clip(rates, -limits, limits), math.atan2(min(horizontal, limit), n[2])


@pytest.mark.parametrize("feedforward", [True, False])
@pytest.mark.parametrize("force_compensation", [True, False])
def test_the_compiled_law_is_the_numpy_forms(feedforward, force_compensation):
    cfg = CFG.replace("controller", feedforward=feedforward, force_compensation=force_compensation).controller
    ctl = PositionController(cfg)
    rng = np.random.default_rng(5)
    for _ in range(500):
        jerk = rng.normal(size=3) if rng.uniform() < 0.5 else None
        r = Reference(rng.normal(size=3), rng.normal(size=3), 3.0 * rng.normal(size=3), rng.uniform(-4, 4), jerk,
                      rng.normal())
        q = frames.quat_normalize(rng.normal(size=4) * [1.0, 0.2, 0.2, 1.0])
        p, v, force = rng.normal(size=3), rng.normal(size=3), 2.0 * rng.normal(size=3)
        torque_rate = rng.normal(size=3) if rng.uniform() < 0.5 else None
        out = ctl.update(r, p, v, q, list(force), 1.5, torque_rate)  # any sequence, not only arrays
        thrust, rates, tilt = _numpy_law(cfg, r, p, v, q, force, 1.5, torque_rate)
        assert out.thrust_m_s2 == pytest.approx(thrust, rel=1e-12, abs=1e-12)
        assert out.tilt_rad == pytest.approx(tilt, rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(out.rates_frd_rad_s, rates, rtol=1e-9, atol=1e-12)
