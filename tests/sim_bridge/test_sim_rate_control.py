"""PX4's rate loop: the gyro filtering that feeds it and the PID (sim_bridge.rate_control)."""

from __future__ import annotations

import math

import pytest
from scipy import signal

from sim_bridge.rate_control import AngularVelocityFilter, RateController, _biquad_lowpass

# PX4's defaults (mc_rate_control_params.c)
PX4_DEFAULTS = {
    "MC_ROLLRATE_P": 0.15, "MC_ROLLRATE_I": 0.2, "MC_ROLLRATE_D": 0.003, "MC_ROLLRATE_FF": 0.0, "MC_ROLLRATE_K": 1.0,
    "MC_PITCHRATE_P": 0.15, "MC_PITCHRATE_I": 0.2, "MC_PITCHRATE_D": 0.003, "MC_PITCHRATE_FF": 0.0, "MC_PITCHRATE_K": 1.0,
    "MC_YAWRATE_P": 0.2, "MC_YAWRATE_I": 0.1, "MC_YAWRATE_D": 0.0, "MC_YAWRATE_FF": 0.0, "MC_YAWRATE_K": 1.0,
    "MC_RR_INT_LIM": 0.3, "MC_PR_INT_LIM": 0.3, "MC_YR_INT_LIM": 0.3, "MC_YAW_TQ_CUTOFF": 2.0,
}  # fmt: skip


def test_the_gyro_low_pass_is_a_2nd_order_butterworth_and_the_d_input_its_derivative() -> None:
    b0, b1, b2, a1, a2 = _biquad_lowpass(400.0, 40.0)
    b, a = signal.butter(2, 40.0, fs=400.0)
    assert (b0, b1, b2) == pytest.approx(tuple(b), rel=1e-12) and (1.0, a1, a2) == pytest.approx(tuple(a), rel=1e-12)
    f = AngularVelocityFilter(400.0, 40.0, 20.0)
    rate, accel = f.update((0.3, 0.0, 0.0), 0.0025)
    assert rate == pytest.approx((0.3, 0.0, 0.0)) and accel == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)  # reset to the first sample
    rates = [f.update((0.3 + 2.0 * k * 0.0025, 0.0, 0.0), 0.0025) for k in range(1, 400)]
    (rate, _, _), (accel, _, _) = rates[-1]
    assert accel == pytest.approx(2.0, rel=1e-3)  # a ramp of 2 rad/s^2
    assert rate == pytest.approx(0.3 + 2.0 * 399 * 0.0025, abs=0.02)  # a 2nd-order lag of ~5.6 ms


def test_the_rate_pid_terms_are_px4s() -> None:
    rc = RateController({**PX4_DEFAULTS, "MC_ROLLRATE_K": 2.0, "MC_PITCHRATE_FF": 0.1})
    # P x K on the error, D x K on the measured angular acceleration, FF on the setpoint
    torque = rc.update((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (1.0, 1.0, 0.0), 0.0025, landed=True)
    assert torque[0] == pytest.approx(2.0 * (0.15 * 1.0 - 0.003 * 1.0))
    assert torque[1] == pytest.approx(0.15 * 1.0 + 0.1 * 1.0)
    assert rc.integral == [0.0, 0.0, 0.0]  # landed: frozen
    for _ in range(400):  # 1 s of a 1 rad/s error
        rc.update((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 1.0, 1.0), 0.0025, landed=False)
    fade = 1.0 - (1.0 / math.radians(400.0)) ** 2  # PX4 lowers I for large errors
    assert rc.integral[1] == pytest.approx(0.2 * fade, rel=1e-9)
    assert rc.integral[2] == pytest.approx(0.1 * fade, rel=1e-9)
    assert rc.integral[0] == pytest.approx(0.3)  # 2 x 0.2 x fade would be 0.39: MC_RR_INT_LIM
    rc.saturated_positive = (False, True, False)  # the allocator can give no more + pitch
    rc.update((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 1.0, 1.0), 0.0025, landed=False)
    assert rc.integral[1] == pytest.approx(0.2 * fade, rel=1e-9)
    rc.update((0.0, 2.0, 0.0), (0.0, 0.0, 0.0), (1.0, 1.0, 1.0), 0.0025, landed=False)
    assert rc.integral[1] < 0.2 * fade  # ... but it may unwind


def test_the_yaw_torque_is_low_passed_at_mc_yaw_tq_cutoff() -> None:
    rc = RateController(PX4_DEFAULTS)  # 2 Hz: tau = 80 ms
    torques = [rc.update((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 0.001, landed=True)[2] for _ in range(80)]
    assert torques[-1] / 0.2 == pytest.approx(1.0 - math.exp(-0.08 * 2.0 * math.pi * 2.0), abs=0.01)
