import numpy as np
import pytest

from groundstation.mission import ACCEL_LIMIT_M_S2, Ramp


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
