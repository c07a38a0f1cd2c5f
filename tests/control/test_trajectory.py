"""Desired trajectories: continuous from rest, their derivatives consistent, the period kept."""


import numpy as np
import pytest

from groundstation.control.trajectory import Circle, FigureEight, Waypoints

DT = 1e-4


def derivative_checks(traj, t_end):
    """Each of velocity, acceleration and jerk is the time derivative of the one before."""
    for t in np.linspace(0.0, t_end, 37):
        a, b = traj.at(t), traj.at(t + DT)
        np.testing.assert_allclose((b.position_ned_m - a.position_ned_m) / DT, a.velocity_ned_m_s, atol=2e-3)
        np.testing.assert_allclose((b.velocity_ned_m_s - a.velocity_ned_m_s) / DT, a.accel_ned_m_s2, atol=2e-3)
        np.testing.assert_allclose((b.accel_ned_m_s2 - a.accel_ned_m_s2) / DT, a.jerk_ned_m_s3, atol=2e-2)


@pytest.mark.parametrize("traj", [Circle(0.5, 6.0, 3.0), FigureEight(1.6, 0.8, 8.0, 3.0)], ids=["circle", "figure8"])
def test_closed_curves_start_at_rest_and_keep_their_period(traj):
    start = traj.at(0.0)
    for v in (start.position_ned_m, start.velocity_ned_m_s, start.accel_ned_m_s2):
        np.testing.assert_allclose(v, 0.0, atol=1e-12)
    derivative_checks(traj, 12.0)
    period = traj.period_s
    a, b = traj.at(20.0), traj.at(20.0 + period)
    np.testing.assert_allclose(a.position_ned_m, b.position_ned_m, atol=1e-9)
    np.testing.assert_allclose(a.velocity_ned_m_s, b.velocity_ned_m_s, atol=1e-9)


def test_figure_eight_has_its_size():
    traj = FigureEight(1.6, 0.8, 8.0, 2.0)
    pts = np.array([traj.at(t).position_ned_m for t in np.linspace(10, 18, 801)])
    assert np.ptp(pts[:, 0]) == pytest.approx(1.6, abs=1e-3)
    assert np.ptp(pts[:, 1]) == pytest.approx(0.8, abs=1e-3)
    assert np.ptp(pts[:, 2]) == 0.0


def test_waypoints_pass_their_points_and_rest_after_the_last():
    traj = Waypoints([0.0, 2.0, 4.0], [[0, 0, 0], [1.0, 0.5, -0.2], [0.0, 1.0, 0.0]])
    np.testing.assert_allclose(traj.at(2.0).position_ned_m, [1.0, 0.5, -0.2], atol=1e-12)
    np.testing.assert_allclose(traj.at(0.0).velocity_ned_m_s, 0.0, atol=1e-12)
    end = traj.at(5.0)
    np.testing.assert_allclose(end.position_ned_m, [0.0, 1.0, 0.0])
    np.testing.assert_allclose(end.velocity_ned_m_s, 0.0)
    derivative_checks(traj, 3.9)
