"""flight_id's fits on synthetic flights with known answers (the identification in real flight is
checked against the simulator's truth in the flight tests)."""

import numpy as np
import pytest

from groundstation import frames
from groundstation.identification import flight_id
from groundstation.identification.thrust_curve import ThrustCurve

DT = 0.01
MASS = 1.1
HOVER = 0.55


def synthetic(drag=(0.3, 0.25, 0.1), delta_gain=-8.0, lag_s=0.08, rate_tau=(0.05, 0.06, 0.25), seed=0):
    rng = np.random.default_rng(seed)
    move = flight_id.IdentificationMove(0.0, np.array([0.0, 0.0, -1.0]), 0.0)
    t = np.arange(0.0, move.duration_s + flight_id.SETTLE_S, DT)
    refs = [move.at(ti) for ti in t]
    v = np.array([r.velocity_ned_m_s for r in refs])
    du = -0.04 * np.array([r.accel_ned_m_s2[2] for r in refs])  # more thrust to climb
    true_f = -np.asarray(drag) * v
    true_f[:, 2] += MASS * delta_gain * du
    k = round(lag_s / DT)
    f_hat = np.vstack([np.repeat(true_f[:1], k, axis=0), true_f[:-k]]) + rng.normal(0, 0.03, true_f.shape)
    s = flight_id.Samples()
    cmd = np.column_stack([np.sin(3 * t), np.cos(2.3 * t), 0.3 * np.sin(1.7 * t)]) * 0.5
    w = np.zeros(3)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    for i, ti in enumerate(t):
        s.tick(ti, v[i], f_hat[i], HOVER + du[i], cmd[i])
        w = w + DT * (cmd[i] - w) / np.asarray(rate_tau)
        q = frames.quat_normalize(frames.quat_mul(q, frames.quat_exp(w * DT)))
        noisy = frames.quat_mul(q, frames.quat_exp(rng.normal(0, 0.0005, 3)))
        s.pose(ti, noisy)
    return s


def test_drag_thrust_gain_and_rate_loop_are_recovered():
    curve = ThrustCurve(HOVER)
    model_gain = curve.gain_m_s2(HOVER)
    r = flight_id.fit(synthetic(), MASS, HOVER, model_gain)
    np.testing.assert_allclose(r.drag_ns_per_m, (0.3, 0.25, 0.1), atol=0.04)
    assert all(e < 0.03 for e in r.drag_sigma_ns_per_m)
    assert r.force_lag_s == pytest.approx(0.08, abs=0.015)
    assert r.thrust_gain_m_s2 == pytest.approx(model_gain + 8.0, abs=1.5)
    # over a few seconds a lag and a delay trade off against each other: their sum is what is known
    for T, delay, want in zip(r.rate_time_constants_s, r.rate_delays_s, (0.05, 0.06, 0.25)):
        assert T + delay == pytest.approx(want, rel=0.25)
    assert all(r2 > 0.9 for r2 in r.rate_fit_r2)
    assert "identified: drag" in r.summary()


def test_an_axis_that_was_not_excited_is_not_guessed():
    s = synthetic()
    s.rates_cmd_frd_rad_s = [np.array([c[0], c[1], 0.0]) for c in s.rates_cmd_frd_rad_s]
    s.thrust_norm = [HOVER] * len(s.thrust_norm)
    r = flight_id.fit(s, MASS, HOVER, ThrustCurve(HOVER).gain_m_s2(HOVER))
    assert r.rate_time_constants_s[2] is None and r.thrust_gain_m_s2 is None
    assert "not excited" in r.summary()


def test_motor_factor_for_reproduces_a_gain():
    curve = ThrustCurve(0.6, px4_factor=0.0)
    quadratic = ThrustCurve(0.6, px4_factor=0.0, motor_factor=1.0)
    k = flight_id.motor_factor_for(curve, quadratic.gain_m_s2(0.6))
    assert k == pytest.approx(1.0, abs=1e-6)
    k = flight_id.motor_factor_for(curve, 1.5 * curve.gain_m_s2(0.6))
    probe = ThrustCurve(0.6, 0.0, k)
    assert probe.gain_m_s2(0.6) == pytest.approx(1.5 * curve.gain_m_s2(0.6), rel=1e-6)


def test_torque_compensation_passes_a_bias_and_not_a_transient():
    from groundstation.control.torque_compensation import TorqueCompensation

    comp = TorqueCompensation(1.0, 0.1)
    bias = np.array([0.01, -0.008, 0.005])
    for _ in range(1000):  # 10 s of a steady offset: all of it
        out = comp.update(0.01, bias)
    np.testing.assert_allclose(out, bias, atol=1e-6)
    comp.reset()
    outs = []
    for k in range(500):  # a 2 Hz swing of ±0.9 rad/s (what an oscillation would feed back)
        outs.append(comp.update(0.01, np.array([0.0, 0.0, 0.9 * np.sin(2 * np.pi * 2 * k * 0.01)]))[2])
    assert max(abs(v) for v in outs) <= 0.1  # never beyond the clip ...
    assert np.ptp(outs[-100:]) / 2 < 0.08  # ... and once settled a 1 s low-pass passes less than a tenth


def test_the_compiled_rate_grid_is_scipys_lfilter():
    """_output_error_sse against the filter it replaced (scipy's lfilter per candidate T)."""
    from scipy import signal

    rng = np.random.default_rng(3)
    cmd, meas = rng.normal(0, 0.4, 300), rng.normal(0, 0.4, 300)
    n, shifts = len(cmd), flight_id._RATE_SHIFTS
    padded = np.concatenate([np.full(shifts.max(), cmd[0]), cmd])
    delayed = np.stack([padded[shifts.max() - k: shifts.max() - k + n] for k in shifts])
    want = np.empty((len(shifts), len(flight_id.RATE_T_S)))
    for k, decay in enumerate(flight_id._RATE_DECAYS):
        w, _ = signal.lfilter([1.0 - decay], [1.0, -decay], delayed, axis=1, zi=np.full((len(shifts), 1), decay * meas[0]))
        want[:, k] = np.sum((w - meas) ** 2, axis=1)
    np.testing.assert_allclose(flight_id._sse_grid(cmd, meas), want, rtol=1e-12)


@pytest.mark.parametrize("collinear", [False, True])
def test_the_compiled_least_squares_are_numpys(collinear):
    """_lsq against numpy's lstsq and pinv, also where a regressor is not excited (a thrust that
    never left hover: its column a multiple of the constant's, rank-deficient)."""
    rng = np.random.default_rng(4)
    A = np.column_stack([rng.normal(0, 1, 200), np.full(200, 0.3) if collinear else rng.normal(0, 1, 200), np.ones(200)])
    y = A @ np.array([0.4, -2.0, 0.1]) + rng.normal(0, 0.05, 200)
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    resid = y - A @ coef
    sse = float(resid @ resid)
    sigma = np.sqrt(np.maximum(np.diag(np.linalg.pinv(A.T @ A) * sse / (len(y) - 3)), 0.0))
    got = flight_id._lsq(y, A)
    np.testing.assert_allclose(got[0], coef, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got[1], sigma, rtol=1e-6, atol=1e-12)
    assert got[2] == pytest.approx(sse, rel=1e-9)
