"""ControlLoop.log_values (what the runtime records every tick) is the flight-log row that
loop.status(now) gives (the columns of groundstation/flightlog.py), number for number, through take-off, calibration,
hold and pushes (the lockstep flight of bench.ukf.loop_step_cost)."""

from __future__ import annotations

from bench import ukf
from groundstation.loop import ControlLoop


def _row(s) -> tuple:
    return (s.t_s, s.mode.value, *s.position_ned_m, *s.velocity_ned_m_s, *s.reference_ned_m,
            *s.reference_velocity_ned_m_s, *s.desired_ned_m, *s.desired_velocity_ned_m_s, *s.force_ned_n, s.force_norm_n, s.thrust_norm, *s.rates_frd_rad_s,
            s.hover_thrust, s.nis, s.pose_age_s)


def test_log_values_are_the_status_row(monkeypatch):
    step, seen = ControlLoop.step, []

    def checked(self, pose, now, vehicle):
        cmd = step(self, pose, now, vehicle)
        want, got = _row(self.status(now)), self.log_values(now)
        assert got[:2] == want[:2]
        assert [f"{v:.6g}" for v in got[2:]] == [f"{v:.6g}" for v in want[2:]]  # as the CSV writes them
        assert all(abs(a - b) <= 1e-12 * max(1.0, abs(b)) for a, b in zip(got[2:], want[2:]))
        seen.append(got[1])
        return cmd

    monkeypatch.setattr(ControlLoop, "step", checked)
    ukf.loop_step_cost(400)
    assert {"idle", "takeoff", "calibrating", "position"} <= set(seen)
