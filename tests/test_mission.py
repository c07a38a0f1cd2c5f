import numpy as np
import pytest

from groundstation.mission import ACCEL_LIMIT_M_S2, Ramp, TouchdownDetector


@pytest.mark.parametrize("length", [0.1, 1.0, 5.0])
def test_ramp_reaches_goal_with_bounded_speed_and_accel(length):
    ramp = Ramp(10.0, np.zeros(3), np.array([0, 0, -length]), 0.5, 0.0)
    ts = np.linspace(10.0, 10.0 + ramp.duration_s + 1, 2000)
    refs = [ramp.at(t) for t in ts]
    pos = np.array([r.position_ned_m for r in refs])
    vel = np.array([r.velocity_ned_m_s for r in refs])
    assert np.linalg.norm(vel, axis=1).max() <= 0.5 + 1e-9
    np.testing.assert_allclose(pos[-1], [0, 0, -length], atol=1e-12)
    # position is the integral of the velocity (continuity)
    integ = np.cumsum(vel[:-1] * np.diff(ts)[:, None], axis=0)
    np.testing.assert_allclose(pos[1:], integ, atol=2e-3)
    assert max(abs(np.linalg.norm(r.accel_ned_m_s2)) for r in refs) <= ACCEL_LIMIT_M_S2 + 1e-9
    assert ramp.done(10.0 + ramp.duration_s)


def _rest(detector, seconds, **sample):
    """Feed the detector `sample` at 100 Hz for `seconds`; True once it said landed."""
    return any(detector.update(k * 0.01, **sample) for k in range(int(seconds * 100)))


def test_touchdown_at_the_floor_with_the_thrust_run_down():
    d = TouchdownDetector(floor_z_ned_m=0.0, hold_s=0.5)
    assert _rest(d, 0.6, z_ned_m=-0.02, vz_ned_m_s=0.02, thrust_fraction_of_hover=0.3)
    assert not _rest(TouchdownDetector(0.0, 0.5), 0.45, z_ned_m=-0.02, vz_ned_m_s=0.02, thrust_fraction_of_hover=0.3)


def test_touchdown_where_the_pose_reads_above_the_floor_but_the_floor_carries_the_weight():
    """SIH's EKF2 on the ground: 0.3 m up and jittering 0.2 m/s; thrust at 23 % of hover and f̂
    pushing up with 75 % of the weight: the floor carries it."""
    sample = dict(z_ned_m=-0.3, vz_ned_m_s=0.2, thrust_fraction_of_hover=0.23)
    assert not _rest(TouchdownDetector(0.0, 0.5), 2.0, **sample)  # the height alone never says so
    assert _rest(TouchdownDetector(0.0, 0.5), 0.6, upward_force_fraction_of_weight=0.75, **sample)


@pytest.mark.parametrize("case", [
    dict(thrust_fraction_of_hover=0.7, upward_force_fraction_of_weight=0.5),   # still flying on its thrust
    dict(thrust_fraction_of_hover=0.3, upward_force_fraction_of_weight=0.2),   # falling: nothing holds it
    dict(thrust_fraction_of_hover=0.3, upward_force_fraction_of_weight=0.7, vz_ned_m_s=0.5),  # sinking fast
])
def test_no_touchdown_in_the_air(case):
    sample = dict(z_ned_m=-0.5, vz_ned_m_s=0.1) | case
    assert not _rest(TouchdownDetector(0.0, 0.5), 3.0, **sample)
