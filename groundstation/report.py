"""What a flight did, measured against the simulator's ground truth.

`evaluate` reads the ground station's flight log and the simulator's truth log (both stamped with
the shared monotonic clock) and returns the report's numbers. The felt dynamics are fitted from the
*true* external force against the vehicle's *true* acceleration and velocity while in interaction
mode: f = M_felt a + D_felt v. (Fitting f̂ against the reference would only read back M and D.)
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from groundstation import flightlog
from groundstation.config import Config

PUSH_EPS_N = 1e-6
SETTLE_AFTER_PUSH_S = 3.0
HOLD_WINDOW_S = 10.0
HOLD_SETTLE_S = 1.5
PLATEAU_FRACTION = 0.98
SWITCH_WINDOW_S = 0.2  # the body-rate command around a switch is judged within this of it
LATENCY_STEP_S, MAX_LATENCY_S = 0.01, 0.25  # the felt latency's grid
RETURN_WINDOW_S = 8.0  # after an interaction, how long the report watches it return onto Λd
RETURNED_M = 0.05  # within this of Λd it is back


def read_truth(path: str | Path) -> dict[str, np.ndarray]:
    """The truth log's columns; a last row cut short (read while the simulator was still writing it,
    or after it was killed) is left out."""
    with Path(path).open() as fh:
        rows = list(csv.DictReader(fh))
    if rows and (None in rows[-1].values() or "" in rows[-1].values()):
        rows.pop()
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]} if rows else {}


def intervals(t: np.ndarray, flag: np.ndarray) -> list[tuple[float, float]]:
    """(start, end) times of the runs where `flag` is true."""
    out, start = [], None
    for ti, f in zip(t, flag):
        if f and start is None:
            start = float(ti)
        elif not f and start is not None:
            out.append((start, float(ti)))
            start = None
    if start is not None:
        out.append((start, float(t[-1])))
    return out


def evaluate(flight_csv: str | Path, truth_csv: str | Path, scenario: str | Path | None, cfg: Config) -> dict:
    result = evaluate_columns(flightlog.read(flight_csv), read_truth(truth_csv), cfg)
    result["scenario"] = str(scenario) if scenario else None
    return result


def evaluate_columns(log: dict, truth: dict, cfg: Config) -> dict:
    """The report from columns: `log` as flightlog.read gives them, `truth` as the truth log's
    (t_mono_s, x_m.., vx_m_s.., ax_m_s2.., fx_n.., armed), on one clock."""
    t = np.array(log["t_s"])
    mode = np.array(log["mode"])
    tt = truth["t_mono_s"]
    f_true = np.column_stack([truth["fx_n"], truth["fy_n"], truth["fz_n"]])
    p_true = np.column_stack([truth["x_m"], truth["y_m"], truth["z_m"]])
    v_true = np.column_stack([truth["vx_m_s"], truth["vy_m_s"], truth["vz_m_s"]])
    a_true = np.column_stack([truth["ax_m_s2"], truth["ay_m_s2"], truth["az_m_s2"]])
    takeoff_rows = np.flatnonzero(mode == "takeoff")
    t0 = float(t[takeoff_rows[0]]) if takeoff_rows.size else float(t[0])

    f_norm = np.linalg.norm(f_true, axis=1)
    pushes = intervals(tt, f_norm > PUSH_EPS_N)
    switching = switching_figures(t, mode, truth, cfg.switching.threshold_n, cfg.switching.dwell_s)
    inter = switching["interaction_intervals"]
    in_inter_truth = np.zeros(tt.shape, bool)
    for a, b in inter:
        in_inter_truth |= (tt >= a) & (tt <= b)

    f_hat = np.column_stack([np.interp(tt, t, log[c]) for c in ("fx_n", "fy_n", "fz_n")])
    plateau = np.zeros(tt.shape, bool)
    for ps, pe in pushes:
        during = (tt >= ps) & (tt <= pe)
        # the plateau: 0.5 s after onset, and not on the ramp down at the end
        plateau |= during & (tt >= ps + 0.5) & (f_norm >= PLATEAU_FRACTION * f_norm[during].max())
    err = np.linalg.norm(f_hat - f_true, axis=1)
    force_rms = float(np.sqrt(np.mean(err[plateau] ** 2))) if plateau.any() else None

    # relative to the desired trajectory Λd (a hold point: its velocity and acceleration are 0)
    if "xd_m" in log:
        p_d = np.column_stack([np.interp(tt, t, log[c]) for c in ("xd_m", "yd_m", "zd_m")])
        v_d = np.column_stack([np.interp(tt, t, log[c]) for c in ("vxd_m_s", "vyd_m_s", "vzd_m_s")])
    else:
        p_d, v_d = p_true.copy(), np.zeros_like(v_true)
    a_d = np.gradient(v_d, tt, axis=0) if len(tt) > 1 else np.zeros_like(v_d)
    x_rel, v_rel, a_rel = p_true - p_d, v_true - v_d, a_true - a_d
    stiff = float(np.mean(cfg.admittance.stiffness_n_per_m)) > 0.0
    mass = damping = stiffness = latency = None
    impedance = (None, None)
    if in_inter_truth.sum() > 50:
        # stack every axis that moved: f_i = M a_i + D v_i (+ K x_i), relative to Λd
        axes = [i for i in range(3) if np.ptp(f_true[in_inter_truth, i]) > 0.1]
        if axes:
            fit = in_inter_truth
            if stiff:  # the spring shows in the return too
                for _, b in inter:
                    fit = fit | ((tt > b) & (tt < b + SETTLE_AFTER_PUSH_S))
            cols = (a_rel, v_rel, x_rel) if stiff else (a_rel, v_rel)
            A = np.vstack([np.column_stack([c[fit, i] for c in cols]) for i in axes])
            y = np.concatenate([f_true[fit, i] for i in axes])
            coef, *_ = np.linalg.lstsq(A, y, rcond=None)
            mass, damping = float(coef[0]), float(coef[1])
            stiffness = float(coef[2]) if stiff else None
            latency, impedance = felt_latency(tt, fit, axes, f_true, cols)

    ref = np.column_stack([np.interp(tt, t, log[c]) for c in ("xr_m", "yr_m", "zr_m")])
    ref_v = np.column_stack([np.interp(tt, t, log[c]) for c in ("vxr_m_s", "vyr_m_s", "vzr_m_s")])
    mode_truth = mode[np.clip(np.searchsorted(t, tt), 0, len(t) - 1)]
    quiet = mode_truth == "position"
    for a, b in pushes + inter:
        quiet &= ~((tt >= a - 0.5) & (tt <= b + SETTLE_AFTER_PUSH_S))
    hover_rms = float(np.sqrt(np.mean(np.sum((p_true[quiet] - ref[quiet]) ** 2, axis=1)))) if quiet.any() else None
    flown = quiet.any() and float(np.ptp(p_d[quiet], axis=0).max()) > 0.05  # a desired trajectory, not a point
    trajectory_rms = float(np.sqrt(np.mean(np.sum(x_rel[quiet] ** 2, axis=1)))) if flown else None
    returns = []
    for a, b in inter:  # how far the hand took it off Λd, and how soon it was back on it (K > 0)
        span = (tt >= a) & (tt <= b + RETURN_WINDOW_S)
        off = np.linalg.norm(x_rel, axis=1)
        after = np.flatnonzero((tt > b) & (tt <= b + RETURN_WINDOW_S))
        far = after[off[after] >= RETURNED_M]
        back = float(tt[far[-1]] - b) if far.size else 0.0
        returns.append({"max_offset_m": round(float(off[span].max()), 3),
                        "return_s": round(back, 2) if not far.size or far[-1] < after[-1] else None})

    drifts = []
    for _, b in inter:
        after = np.flatnonzero((tt > b) & (np.linalg.norm(ref_v, axis=1) < 0.01) & (mode_truth == "position"))
        if not after.size:
            continue
        # the vehicle still closes its tracking lag on the stopped reference for a moment: that is
        # not a drift, so the hold is judged from HOLD_SETTLE_S after the reference stopped
        s = int(np.searchsorted(tt, tt[after[0]] + HOLD_SETTLE_S))
        if s >= len(tt):
            continue
        window = (tt >= tt[s]) & (tt <= tt[s] + HOLD_WINDOW_S) & (mode_truth == "position")
        for ps, _ in pushes:
            if ps > tt[s]:
                window &= tt < ps  # the next push ends the hold
        if window.sum() > 10:
            drifts.append({"start_s": round(float(tt[s] - t0), 2), "window_s": round(float(tt[window][-1] - tt[s]), 2),
                           "drift_m": round(float(np.max(np.linalg.norm(p_true[window] - p_true[s], axis=1))), 4)})

    switch_rates = switch_body_rates(t, mode, log)

    target = cfg.mission.takeoff_height_m
    ground = p_true[0, 2]
    height = ground - p_true[:, 2]
    armed = truth["armed"]
    hover_thrust = np.array(log["hover_thrust"])
    m_cfg = float(np.mean(cfg.admittance.mass_kg))
    d_cfg = float(np.mean(cfg.admittance.damping_ns_per_m))
    return {
        "takeoff_ok": bool(height.max() > 0.9 * target and np.any(mode == "position")),
        "landed_ok": bool(height[-1] < 0.05 and armed[-1] == 0 and mode[-1] == "landed"),
        "max_height_m": round(float(height.max()), 3),
        "pushes_s": [[round(a - t0, 3), round(b - t0, 3)] for a, b in pushes],
        "interaction_intervals": [[round(a - t0, 3), round(b - t0, 3)] for a, b in inter],
        "switches": switching["switches"],
        "false_switches": switching["false_switches"],
        "detect_delay_s": switching["detect_delay_s"],
        "force_rms_error_n": None if force_rms is None else round(force_rms, 4),
        "apparent_mass_kg": None if mass is None else round(mass, 4),
        "apparent_damping_ns_per_m": None if damping is None else round(damping, 4),
        "apparent_stiffness_n_per_m": None if stiffness is None else round(stiffness, 4),
        "felt_latency_s": latency,
        "impedance_mass_kg": impedance[0],
        "impedance_damping_ns_per_m": impedance[1],
        "configured_stiffness_n_per_m": float(np.mean(cfg.admittance.stiffness_n_per_m)),
        "trajectory_rms_m": None if trajectory_rms is None else round(trajectory_rms, 4),
        "returns": returns,
        "configured_mass_kg": m_cfg,
        "configured_damping_ns_per_m": d_cfg,
        "mass_error_percent": None if mass is None else round(100 * (mass - m_cfg) / m_cfg, 1),
        "damping_error_percent": None if damping is None else round(100 * (damping - d_cfg) / d_cfg, 1),
        "hover_rms_m": None if hover_rms is None else round(hover_rms, 4),
        "hold_drift": drifts,
        "hover_thrust_identified": round(float(hover_thrust[-1]), 4),
        "switch_max_body_rate_rad_s": switch_rates,
        "feedforward": cfg.controller.feedforward,
        "force_compensation": cfg.controller.force_compensation,
        "flight_duration_s": round(float(t[-1] - t0), 2),
    }


def felt_latency(tt: np.ndarray, fit: np.ndarray, axes: list[int], f_true: np.ndarray, cols) -> tuple:
    """The hand's force and the motion it makes, with the delay between them fitted too:
    f(t − δ) = M a(t) + D v(t) (+ K x(t)) over the same samples, δ on a grid of LATENCY_STEP_S up to
    MAX_LATENCY_S. A plain fit reads a delay as extra mass and less damping; this one gives the
    impedance the hand feels and, apart, how late (the estimator's lag, the vehicle's). Returns
    (δ s, (M kg, D N·s/m)), rounded."""
    dt = float(np.median(np.diff(tt))) if len(tt) > 1 else LATENCY_STEP_S
    rows = np.flatnonzero(fit)
    best = None
    for delay in np.arange(0.0, MAX_LATENCY_S + 1e-9, LATENCY_STEP_S):
        k = int(round(delay / dt))
        keep = rows[rows >= k]
        A = np.vstack([np.column_stack([c[keep, i] for c in cols]) for i in axes])
        y = np.concatenate([f_true[keep - k, i] for i in axes])
        coef, *_ = np.linalg.lstsq(A, y, rcond=None)
        sse = float(np.mean((A @ coef - y) ** 2))
        if best is None or sse < best[0]:
            best = (sse, delay, coef)
    _, delay, coef = best
    return round(float(delay), 3), (round(float(coef[0]), 4), round(float(coef[1]), 4))


def switching_figures(t: np.ndarray, mode: np.ndarray, truth: dict | None, threshold_n: float,
                      dwell_s: float) -> dict:
    """What the switching rule did on one flight (`t`, `mode` per tick; `truth` as evaluate_columns
    takes it, on the same clock): its interaction intervals and switches (into and out of
    interaction); with the truth also the false switches (interaction far from every true push) and
    per push the detection delay (None: never detected). Without it those two are None."""
    inter = intervals(t, np.asarray(mode) == "interaction")
    out = {"interaction_intervals": inter, "switches": 2 * len(inter), "false_switches": None, "detect_delay_s": None}
    if not truth:
        return out
    tt = truth["t_mono_s"]
    f_norm = np.linalg.norm(np.column_stack([truth["fx_n"], truth["fy_n"], truth["fz_n"]]), axis=1)
    pushes = intervals(tt, f_norm > PUSH_EPS_N)

    def near_push(a: float, b: float) -> bool:
        return any(a <= pe + dwell_s + SETTLE_AFTER_PUSH_S and b >= ps for ps, pe in pushes)

    out["false_switches"] = sum(1 for a, b in inter if not near_push(a, b))
    # detection delay: from the moment the push could be detected (the true |f| first above the
    # threshold) to the switch, so a push's ramp does not count as the ground station's delay
    delays = []
    for ps, pe in pushes:
        above = np.flatnonzero((tt >= ps) & (tt <= pe) & (f_norm > threshold_n))
        detectable = float(tt[above[0]]) if above.size else ps
        starts = [a for a, _ in inter if ps <= a <= pe + dwell_s + 1.0]
        delays.append(round(float(starts[0] - detectable), 3) if starts else None)
    out["detect_delay_s"] = delays
    return out


def switch_body_rates(t: np.ndarray, mode: np.ndarray, log: dict) -> list[float]:
    """The largest commanded body rate |(p, q, r)| (FRD, rad/s) within SWITCH_WINDOW_S of each switch
    into or out of interaction, in order: what a jolt at a switch would show."""
    if "p_rad_s" not in log:
        return []
    rates = np.linalg.norm(np.column_stack([log[c] for c in ("p_rad_s", "q_rad_s", "r_rad_s")]), axis=1)
    inter = mode == "interaction"
    at = t[1:][inter[1:] != inter[:-1]]
    return [round(float(rates[np.abs(t - s) <= SWITCH_WINDOW_S].max()), 3) for s in at]


def table(r: dict) -> str:
    """The flight's numbers as a Markdown table, next to what was configured."""
    def f(v, fmt="{:.3f}"):
        return "n/a" if v is None else fmt.format(v)

    rows = [
        ("pushes (s after take-off)", ", ".join(f"{a:.1f}–{b:.1f}" for a, b in r["pushes_s"]), ""),
        ("interaction intervals (s)", ", ".join(f"{a:.1f}–{b:.1f}" for a, b in r["interaction_intervals"]), ""),
        ("mode switches", str(r["switches"]), "2 per push"),
        ("false switches", str(r["false_switches"]), "0"),
        ("detection delay per push (s), from the true force above the threshold", ", ".join(f(d, "{:.2f}") for d in r["detect_delay_s"]), "≤ dwell + 0.2"),
        ("f̂ RMS error on the plateaus (N)", f(r["force_rms_error_n"]), "< 0.1"),
        ("felt mass (kg)", f(r["apparent_mass_kg"]), f"{r['configured_mass_kg']:g}"),
        ("felt damping (N·s/m)", f(r["apparent_damping_ns_per_m"]), f"{r['configured_damping_ns_per_m']:g}"),
        ("felt impedance with its latency: M (kg), D (N·s/m), latency (s)",
         f"{f(r.get('impedance_mass_kg'))}, {f(r.get('impedance_damping_ns_per_m'))}, {f(r.get('felt_latency_s'), '{:.2f}')}",
         f"{r['configured_mass_kg']:g}, {r['configured_damping_ns_per_m']:g}, —"),
        ("hover RMS (m)", f(r["hover_rms_m"], "{:.4f}"), "< 0.02"),
        ("hold drift after release (m)", ", ".join(f(d["drift_m"], "{:.4f}") for d in r["hold_drift"]) or "n/a", "< 0.05 over 10 s"),
        ("hover thrust identified", f(r["hover_thrust_identified"], "{:.4f}"), ""),
        ("largest body-rate command within 0.2 s of each switch (rad/s)",
         ", ".join(f(v, "{:.2f}") for v in r.get("switch_max_body_rate_rad_s", [])) or "n/a", "≤ 0.5"),
    ]
    lines = ["| quantity | this flight | configured / target |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    return "\n".join(lines) + "\n"


def summary(r: dict) -> str:
    def f(v, unit=""):
        return "n/a" if v is None else f"{v}{unit}"

    lines = [
        f"take-off {'ok' if r['takeoff_ok'] else 'FAILED'} (max height {r['max_height_m']} m), "
        f"landing {'ok' if r['landed_ok'] else 'FAILED'}",
        f"pushes (s after take-off): {r['pushes_s']}",
        f"interaction intervals:     {r['interaction_intervals']}  false switches: {r['false_switches']}",
        f"detection delay per push:  {r['detect_delay_s']} s (from the true force above the threshold)",
        f"force estimate RMS error on the plateaus: {f(r['force_rms_error_n'], ' N')}",
        f"felt mass {f(r['apparent_mass_kg'], ' kg')} (configured {r['configured_mass_kg']}, "
        f"{f(r['mass_error_percent'], ' %')}), felt damping {f(r['apparent_damping_ns_per_m'], ' N·s/m')} "
        f"(configured {r['configured_damping_ns_per_m']}, {f(r['damping_error_percent'], ' %')})",
        f"felt impedance with its latency fitted apart: M {f(r.get('impedance_mass_kg'), ' kg')}, "
        f"D {f(r.get('impedance_damping_ns_per_m'), ' N·s/m')}, {f(r.get('felt_latency_s'), ' s')} late",
        f"hover RMS {f(r['hover_rms_m'], ' m')}, hold drift after release: "
        + (", ".join(f"{d['drift_m']} m over {d['window_s']} s" for d in r["hold_drift"]) or "n/a"),
        f"hover thrust identified in flight: {r['hover_thrust_identified']}",
        f"largest body-rate command within {SWITCH_WINDOW_S} s of each switch: {r.get('switch_max_body_rate_rad_s')} rad/s",
    ]
    return "\n".join(lines)


def fleet_table(reports: list[dict]) -> str:
    """One line per vehicle of a fleet flight (each dict: `sysid` and that vehicle's report)."""
    def f(v, fmt="{:.3f}"):
        return "n/a" if v is None else fmt.format(v)

    lines = ["| vehicle | take-off / landing | pushes | interaction intervals (s) | false switches | "
             "delays (s) | felt M (kg) | felt D (N·s/m) | hover RMS (m) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in reports:
        lines.append(
            f"| {r['sysid']} | {'ok' if r['takeoff_ok'] else 'FAILED'} / {'ok' if r['landed_ok'] else 'FAILED'} "
            f"| {len(r['pushes_s'])} | {', '.join(f'{a:.1f}–{b:.1f}' for a, b in r['interaction_intervals']) or '–'} "
            f"| {r['false_switches']} | {', '.join(f(d, '{:.2f}') for d in r['detect_delay_s']) or '–'} "
            f"| {f(r['apparent_mass_kg'])} | {f(r['apparent_damping_ns_per_m'])} | {f(r['hover_rms_m'], '{:.4f}')} |")
    return "\n".join(lines) + "\n"
