"""In-flight identification of what a vehicle does not tell: its rotor drag, the true gain of its
thrust curve at hover, and its onboard rate loop's response.

After the hover calibration the reference flies IdentificationMove: out and back along a diagonal,
up and down, with a yaw swing, on minimum-jerk legs (a few tenths of a metre, under 1 m/s: a move a
lab's operator expects at take-off, not a manoeuvre). Nothing pushes the vehicle then, so whatever
force the estimator reads is the model's error:

    f̂_xy = −D_xy v_xy + b_xy                               (rotor and body drag; world NED)
    f̂_z  = −D_z v_z + m·(c_model(u) − c_true(u)) + b_z       (the thrust curve's gain error)
    c_model(u) − c_true(u) ≈ ΔG·(u − u_hover)

The force estimate lags what it estimates (its Kalman dynamics, ~0.1 s), so each regression is made
against regressors delayed by the lag that fits best. The rate loop is fitted output-error: the
first-order response ω̇ = (ω_cmd(t − δ) − ω)/T that best reproduces the measured body rates (FRD),
per axis, on a grid of T and δ. Every number comes with its 1-σ uncertainty or fit quality, and a
quantity the move did not excite is reported as such, never guessed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from groundstation import frames
from groundstation.control.position import Reference

LEG_S = 1.5  # each leg of the move; the whole move is two legs
SETTLE_S = 0.6  # after the move, before the fit (the last leg's tail is still in the force estimate)
LAGS_S = np.arange(0.0, 0.21, 0.02)  # candidate force-estimate lags
RATE_T_S = np.geomspace(0.02, 0.6, 40)  # candidate rate-loop time constants
RATE_DELAYS_S = np.arange(0.0, 0.081, 0.01)
MIN_RATE_EXCITATION_RAD_S = 0.08  # an axis whose commanded rate stayed below this was not excited
GRID_DT_S = 0.01


class IdentificationMove:
    """Out along `offset_ned_m` (and `yaw_swing_rad`) and back, from rest to rest, each leg the
    minimum-jerk quintic (zero velocity and acceleration at both ends) over LEG_S."""

    def __init__(self, t0_s: float, start_ned_m: np.ndarray, yaw_rad: float,
                 offset_ned_m=(0.3, 0.3, 0.3), yaw_swing_rad: float = 0.3):
        self.t0_s = t0_s
        self.start = np.array(start_ned_m, float)
        self.offset = np.array(offset_ned_m, float)
        self.yaw0 = yaw_rad
        self.yaw_swing = yaw_swing_rad
        self.duration_s = 2 * LEG_S

    def done(self, t_s: float) -> bool:
        return t_s - self.t0_s >= self.duration_s

    def at(self, t_s: float) -> Reference:
        t = min(max(t_s - self.t0_s, 0.0), self.duration_s)
        out = t < LEG_S
        u = (t if out else t - LEG_S) / LEG_S
        s = u**3 * (10 - 15 * u + 6 * u * u)
        ds = 30 * u * u * (1 - u) ** 2 / LEG_S
        dds = 60 * u * (1 - u) * (1 - 2 * u) / LEG_S**2
        ddds = (60 - 360 * u + 360 * u * u) / LEG_S**3
        sign, base = (1.0, 0.0) if out else (-1.0, 1.0)
        frac = base + sign * s
        return Reference(self.start + frac * self.offset, sign * ds * self.offset, sign * dds * self.offset,
                         self.yaw0 + frac * self.yaw_swing, sign * ddds * self.offset)


@dataclass
class Samples:
    """What the loop records each tick of the move (world NED; body FRD for the rates)."""

    t_s: list = field(default_factory=list)
    velocity_ned_m_s: list = field(default_factory=list)
    force_ned_n: list = field(default_factory=list)
    thrust_norm: list = field(default_factory=list)
    rates_cmd_frd_rad_s: list = field(default_factory=list)
    pose_t_s: list = field(default_factory=list)  # the fused poses, for the measured body rates
    pose_q: list = field(default_factory=list)

    def tick(self, t_s, velocity, force, thrust_norm, rates_cmd) -> None:
        self.t_s.append(t_s)
        self.velocity_ned_m_s.append(np.array(velocity, float))
        self.force_ned_n.append(np.array(force, float))
        self.thrust_norm.append(float(thrust_norm))
        self.rates_cmd_frd_rad_s.append(np.array(rates_cmd, float))

    def pose(self, t_s, q_frd_to_ned) -> None:
        self.pose_t_s.append(t_s)
        self.pose_q.append(np.array(q_frd_to_ned, float))


@dataclass(frozen=True)
class Identified:
    drag_ns_per_m: tuple[float, float, float]  # world NED x, y, z
    drag_sigma_ns_per_m: tuple[float, float, float]
    force_lag_s: float
    thrust_gain_m_s2: float | None  # the true d(collective accel)/du at hover; None: not identified
    thrust_gain_sigma_m_s2: float | None
    rate_time_constants_s: tuple[float | None, float | None, float | None]  # FRD roll, pitch, yaw
    rate_delays_s: tuple[float | None, float | None, float | None]
    rate_fit_r2: tuple[float | None, float | None, float | None]
    command_delay_s: float | None = None  # the dead time roll and pitch share (one delay, both fits)

    def summary(self) -> str:
        d, sd = self.drag_ns_per_m, self.drag_sigma_ns_per_m
        drag = ", ".join(f"{v:.3f}±{e:.3f}" for v, e in zip(d, sd))
        gain = ("not excited" if self.thrust_gain_m_s2 is None
                else f"{self.thrust_gain_m_s2:.1f}±{self.thrust_gain_sigma_m_s2:.1f} m/s² per unit")
        rates = ", ".join("n/a" if T is None else f"{T * 1e3:.0f} ms (+{dl * 1e3:.0f} ms, R² {r:.2f})"
                          for T, dl, r in zip(self.rate_time_constants_s, self.rate_delays_s, self.rate_fit_r2))
        return f"identified: drag (N·s/m, NED) {drag}; thrust gain at hover {gain}; rate loop (FRD) {rates}"


def fit(samples: Samples, mass_kg: float, hover_thrust: float, model_gain_m_s2: float) -> Identified:
    """Fit drag, thrust gain and rate loop to the samples of one move (see the module docstring)."""
    t = np.asarray(samples.t_s)
    grid = np.arange(t[0], t[-1], GRID_DT_S)
    v = _resample(grid, t, np.asarray(samples.velocity_ned_m_s))
    f = _resample(grid, t, np.asarray(samples.force_ned_n))
    du = _resample(grid, t, np.asarray(samples.thrust_norm)[:, None])[:, 0] - hover_thrust
    lags_k = np.round(LAGS_S / GRID_DT_S).astype(np.int64)
    coefs, sigmas, sse = _lag_fits(f, v, np.ascontiguousarray(du), float(mass_kg), lags_k)
    best = int(np.argmin(sse))  # the first of equals, as a strict "better than the best so far"
    lag = LAGS_S[best]
    fits = [(coefs[best, i], sigmas[best, i]) for i in range(3)]
    drag = tuple(-float(c[0][0]) for c in fits)
    drag_sigma = tuple(float(c[1][0]) for c in fits)
    excited = np.ptp(du) > 0.02
    gain = gain_sigma = None
    if excited:
        delta_gain, delta_sigma = float(fits[2][0][1]), float(fits[2][1][1])
        gain, gain_sigma = model_gain_m_s2 - delta_gain, delta_sigma
    rates, shared = _rate_fits(samples, grid)
    return Identified(drag, drag_sigma, float(lag), gain, gain_sigma,
                      tuple(r[0] for r in rates), tuple(r[1] for r in rates), tuple(r[2] for r in rates), shared)


def _resample(grid: np.ndarray, t: np.ndarray, values: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(grid, t, values[:, i]) for i in range(values.shape[1])])


# Compiled, as _output_error_sse: a fleet that took off together ends its moves on the same tick,
# and each fit runs inside its vehicle's tick (numpy's lstsq and pinv, ~0.1 ms a call on a 3-column
# system, were a third of the ~10 ms a fit took in Python; 16 vehicles of one worker then stalled
# its ticks past the mocap-loss failsafe). The same LAPACK routines (gelsd, SVD) with numpy's
# default cut-offs; tests/control/test_flight_id.py holds them to numpy's.
@njit("Tuple((f8[::1], f8[::1], f8))(f8[::1], f8[:, ::1])", cache=True)
def _lsq(y, A):
    """(coefficients, their 1-σ from the residual, residual sum of squares)."""
    coef = np.linalg.lstsq(A, y, rcond=np.finfo(np.float64).eps * max(A.shape[0], A.shape[1]))[0]
    resid = y - A @ coef
    dof = max(A.shape[0] - A.shape[1], 1)
    sse = resid @ resid
    cov = np.linalg.pinv(A.T @ A) * (sse / dof)
    return coef, np.sqrt(np.maximum(np.diag(cov), 0.0)), sse


@njit("Tuple((f8[:, :, ::1], f8[:, :, ::1], f8[::1]))(f8[:, ::1], f8[:, ::1], f8[::1], f8, i8[::1])", cache=True)
def _lag_fits(f, v, du, mass_kg, lags_k):
    """Per candidate lag k (grid steps): f̂_x, f̂_y against (v, 1) and f̂_z against (v_z, m·Δu, 1),
    the regressors k steps earlier; each fit's coefficients and 1-σ (zero-padded to 3) and the
    lag's summed residual."""
    n, L = f.shape[0], lags_k.size
    coefs, sigmas, total = np.zeros((L, 3, 3)), np.zeros((L, 3, 3)), np.empty(L)
    for j in range(L):
        k = lags_k[j]
        m = n - k
        sse = 0.0
        for axis in range(3):
            A = np.empty((m, 3 if axis == 2 else 2))
            A[:, 0] = v[:m, axis]
            if axis == 2:
                A[:, 1] = mass_kg * du[:m]
            A[:, A.shape[1] - 1] = 1.0
            c, sigma, e = _lsq(np.ascontiguousarray(f[k:, axis]), A)
            coefs[j, axis, :c.size] = c
            sigmas[j, axis, :c.size] = sigma
            sse += e
        total[j] = sse
    return coefs, sigmas, total


def measured_rates(t_s: np.ndarray, q: np.ndarray, span: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Body rates (FRD, rad/s) from the poses by central differences over ±span samples:
    ω ≈ log(q(t−)* ⊗ q(t+)) / (t+ − t−), at the midpoint times (all samples in one batch)."""
    if len(t_s) <= 2 * span:
        return np.empty(0), np.empty((0, 3))
    before, after = q[: len(q) - 2 * span], q[2 * span:]
    dt = (t_s[2 * span:] - t_s[: len(t_s) - 2 * span])[:, None]
    w = frames.quat_log(frames.quat_mul(frames.quat_conj(before), after)) / dt
    return 0.5 * (t_s[2 * span:] + t_s[: len(t_s) - 2 * span]), w


def _rate_fits(samples: Samples, grid: np.ndarray) -> tuple[list[tuple], float | None]:
    """Per FRD axis (T, delay, R²); and the one delay roll and pitch fit best together (each with
    its own T): a single axis's delay trades against its T on the 10 ms grid, two axes pin it."""
    if len(samples.pose_t_s) < 20:
        return [(None, None, None)] * 3, None
    tm, wm = measured_rates(np.asarray(samples.pose_t_s), np.asarray(samples.pose_q))
    cmd = _resample(grid, np.asarray(samples.t_s), np.asarray(samples.rates_cmd_frd_rad_s))
    meas = _resample(grid, tm, wm)
    sse = [_sse_grid(cmd[:, i], meas[:, i]) for i in range(3)]
    fits = [_best(s, meas[:, i]) for i, s in enumerate(sse)]
    shared = None
    if sse[0] is not None and sse[1] is not None:
        shared = float(RATE_DELAYS_S[int(np.argmin(sse[0].min(axis=1) + sse[1].min(axis=1)))])
    return fits, shared


def _best(sse: np.ndarray | None, meas: np.ndarray) -> tuple[float | None, float | None, float | None]:
    """The (T, delay, R²) of ω̇ = (ω_cmd(t − delay) − ω)/T that best reproduces `meas` (output
    error), from its _sse_grid; all None where the axis was not excited."""
    if sse is None:
        return None, None, None
    i, k = np.unravel_index(int(np.argmin(sse)), sse.shape)
    total = float(np.sum((meas - meas.mean()) ** 2))
    return float(RATE_T_S[k]), float(RATE_DELAYS_S[i]), (1.0 - float(sse[i, k]) / total if total > 0 else None)


def _sse_grid(cmd: np.ndarray, meas: np.ndarray) -> np.ndarray | None:
    """The output error's sum of squares over (RATE_DELAYS_S × RATE_T_S); None: not excited."""
    if np.max(np.abs(cmd)) < MIN_RATE_EXCITATION_RAD_S:
        return None
    return _output_error_sse(np.ascontiguousarray(cmd, np.float64), np.ascontiguousarray(meas, np.float64),
                             _RATE_SHIFTS, _RATE_DECAYS)


_RATE_SHIFTS = np.round(RATE_DELAYS_S / GRID_DT_S).astype(np.int64)
_RATE_DECAYS = np.exp(-GRID_DT_S / RATE_T_S)


@njit("f8[:, ::1](f8[::1], f8[::1], i8[::1], f8[::1])", cache=True)
def _output_error_sse(cmd, meas, shifts, decays):
    """sse[i, k] = Σ_j (w[j] − meas[j])² of the first-order response to the command delayed by
    shifts[i] grid steps (held at cmd[0] before the start), w[j] = (1 − decays[k])·u[j] +
    decays[k]·w[j − 1] from w[−1] = meas[0]: scipy's lfilter([1 − d], [1, −d], zi = d·meas[0]) in
    its order of operations, the delays side by side (one pass over the samples per T), 40 × 9
    responses in ~0.2 ms where lfilter's 40 calls took ~2 ms."""
    n, m = cmd.size, shifts.size
    sse = np.empty((m, decays.size))
    z, acc = np.empty(m), np.empty(m)
    for k in range(decays.size):
        d = decays[k]
        b = 1.0 - d
        z[:] = d * meas[0]
        acc[:] = 0.0
        for j in range(n):
            mj = meas[j]
            for i in range(m):
                shift = shifts[i]
                w = b * (cmd[j - shift] if j >= shift else cmd[0]) + z[i]
                z[i] = d * w
                e = w - mj
                acc[i] += e * e
        sse[:, k] = acc
    return sse


def motor_factor_for(curve, gain_m_s2: float) -> float:
    """The motor factor (0..1) whose curve, through the vehicle's THR_MDL_FAC and the same hover
    command, has this gain at hover (bisection: the gain grows with the factor)."""
    lo, hi = 0.0, 1.0
    probe = type(curve)(curve.hover_thrust, curve.px4_factor)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        probe.set_motor_factor(mid)
        if probe.gain_m_s2(curve.hover_thrust) < gain_m_s2:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
