"""The figures of docs/px4.md, measured on PX4 SIH with the daemon on `--mocap vehicle` (not a test):

  PX4_BUILD_DIR=... .venv/bin/python tests_px4/measure_sih.py OUT_DIR [--speed F] [--hold-s S] [--runs LIST]

1. PX4's own clock, the daemon connected without taking off for `hold-s` + 5 s: pose age over time
   (the daemon's `mocap.latency_ms`: arrival minus the capture time it maps from time_boot_ms), the
   vehicle clock against the host's, the streams' rates when asked for 100 Hz, the poses counted as
   dropped and why, and PX4's TIMESYNC answers (asked before the daemon starts).
2. A flight with the daemon untouched (default config): false switches and wander.
3. A flight with `switching.threshold_n=5` (it cannot switch): wander and f̂ per axis in position hold.
Flights 2 and 3 run SIH at `--speed` (PX4_SIM_SPEED_FACTOR, default 1.03: a clock at or above the
host's, or the flight ends in the mocap-loss failsafe within seconds, which 1. shows).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from groundstation import flightlog  # noqa: E402
from procs import read_truth  # noqa: E402
from px4procs import CLOCK_MATCHED_SPEED, Px4Procs  # noqa: E402

NO_SWITCHING = ("--set", "switching.threshold_n=5", "--set", "safety.max_force_n=20")
TIMESYNC_PROBES = 20


def timesync_probe(port: int) -> dict:
    """TIMESYNC requests (tc1 = 0, ts1 = host monotonic ns) on PX4's offboard link, and what comes back."""
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="common")
    replies, own, boot_ms = [], [], []
    try:
        conn.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
        for _ in range(TIMESYNC_PROBES):
            sent = time.monotonic_ns()
            conn.mav.timesync_send(0, sent)
            deadline = time.monotonic() + 0.5
            while time.monotonic() < deadline:
                msg = conn.recv_match(blocking=True, timeout=0.1)
                if msg is None:
                    continue
                if msg.get_type() == "ATTITUDE":
                    boot_ms.append(msg.time_boot_ms)
                elif msg.get_type() == "TIMESYNC" and msg.tc1 == 0:
                    own.append(msg.ts1)  # PX4's own request: its clock in ts1
                elif msg.get_type() == "TIMESYNC" and msg.ts1 == sent:
                    replies.append({"rtt_ms": (time.monotonic_ns() - sent) / 1e6, "tc1_ns": msg.tc1,
                                    "boot_ms_near": boot_ms[-1] if boot_ms else None})
                    break
    finally:
        conn.close()
    tc1 = np.array([r["tc1_ns"] for r in replies], dtype=np.int64)
    near = np.array([r["boot_ms_near"] for r in replies], float)
    return {"answered": len(replies), "asked": TIMESYNC_PROBES,
            "rtt_ms_median": round(float(np.median([r["rtt_ms"] for r in replies])), 2) if replies else None,
            "tc1_minus_time_boot_ms": round(float(np.median(tc1 / 1e6 - near)), 1) if replies else None,
            "tc1_multiple_of_4ms": bool(np.all(tc1 % 4_000_000 == 0)) if replies else None,
            "px4_requests_seen": len(own)}


def tlog_streams(path: Path) -> dict:
    """Rates (per host second) and time_boot_ms steps of the pose streams; PX4's clock against the host's."""
    conn = mavutil.mavlink_connection(str(path), dialect="common")
    rows = collections.defaultdict(list)
    while (msg := conn.recv_match()) is not None:
        if msg.get_type() in ("ATTITUDE_QUATERNION", "LOCAL_POSITION_NED") and msg.get_srcSystem() == 1:
            rows[msg.get_type()].append((msg._timestamp, msg.time_boot_ms * 1e-3))
    out = {}
    for kind, values in rows.items():
        a = np.array(values)[len(values) // 10:]  # after the rate request took effect
        host_s, boot_s = a[-1, 0] - a[0, 0], a[-1, 1] - a[0, 1]
        steps = collections.Counter(np.round(np.diff(a[:, 1]) * 1e3).astype(int).tolist())
        out[kind] = {"rate_hz": round(len(a) / host_s, 1), "px4_s_per_host_s": round(boot_s / host_s, 4),
                     "boot_steps_ms": dict(steps.most_common(4)), "over_s": round(host_s, 1)}
    return out


def pose_age_ms(statuses: list[dict], every_s: float = 10.0) -> list[tuple[float, float | None]]:
    """(s since the first status line, the daemon's mean pose age over its last 200 poses, ms)."""
    t0 = statuses[0]["t"]
    picked = {}
    for st in statuses:
        picked.setdefault(round((st["t"] - t0) / every_s) * every_s, st["mocap"]["latency_ms"])
    return sorted(picked.items())


def hold_figures(procs: Px4Procs, flight_csv: Path) -> dict:
    log, truth = flightlog.read(flight_csv), read_truth(procs.truth)  # complete: PX4 has stopped
    t, mode = np.array(log["t_s"]), np.array(log["mode"])
    held = np.isin(mode, ("position", "interaction"))
    if not held.any():
        return {"held_s": 0.0}
    start, end = t[held][0], t[held][-1]
    tt = truth["t_mono_s"]
    p = np.column_stack([truth["x_m"], truth["y_m"], truth["z_m"]])
    hold_point = p[np.searchsorted(tt, start)]
    during = (tt >= start) & (tt <= end)
    f = np.column_stack([log["fx_n"], log["fy_n"], log["fz_n"]])[mode == "position"]
    rates = np.column_stack([log["p_rad_s"], log["q_rad_s"], log["r_rad_s"]])[mode == "position"]
    est_minus_truth = np.column_stack([np.interp(tt[during], t, log[c]) for c in ("x_m", "y_m", "z_m")]) - p[during]
    events = procs.events()
    return {
        "held_s": round(float(end - start), 1), "false_switches": events.count("interaction: |f|"),
        "wander_max_m": round(float(np.max(np.linalg.norm(p[during] - hold_point, axis=1))), 3),
        "f_norm_median_n": round(float(np.median(np.linalg.norm(f, axis=1))), 3),
        "f_norm_p95_n": round(float(np.percentile(np.linalg.norm(f, axis=1), 95)), 3),
        "f_bias_n": [round(float(v), 3) for v in f.mean(axis=0)],
        "f_sigma_n": [round(float(v), 3) for v in f.std(axis=0)],
        "rates_cmd_sigma_rad_s": [round(float(v), 3) for v in rates.std(axis=0)],
        # the ground station's estimate (fed by PX4's EKF) against SIH's truth, NED: offset and spread
        "estimate_minus_truth_mean_m": [round(float(v), 3) for v in est_minus_truth.mean(axis=0)],
        "estimate_minus_truth_sigma_m": [round(float(v), 3) for v in est_minus_truth.std(axis=0)],
        "nis_median": round(float(np.median(np.array(log["nis"])[mode == "position"])), 2),
        "failsafe": "failsafe" in events,
    }


def run(out: Path, speed: float | None, *daemon_args: str, timesync: bool = False) -> tuple[Px4Procs, dict]:
    out.mkdir(parents=True, exist_ok=True)
    procs = Px4Procs(out)
    try:
        procs.vehicle(speed=speed)
        found = {"timesync": timesync_probe(procs.port)} if timesync else {}
        gs = procs.daemon(*daemon_args)
        gs.wait(600)
        found["last_status"] = {k: gs.last[k] for k in ("mode", "armed", "mocap", "poses_rejected")}
        mocap = gs.last["mocap"]
        found["dropped_fraction"] = round(mocap["dropped"] / max(mocap["frames"] + mocap["dropped"], 1), 3)
        found["pose_age_ms"] = pose_age_ms(gs.statuses)
        flight = next(out.glob("flight-*.csv"))
        found["flight_csv"] = str(flight)
        found["streams"] = tlog_streams(flight.with_suffix(".tlog"))
    finally:
        procs.close()
    return procs, found


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--speed", type=float, default=CLOCK_MATCHED_SPEED)
    ap.add_argument("--hold-s", type=float, default=60.0)
    ap.add_argument("--runs", default="clock,untouched,no_switching", help="which of the three (comma-separated)")
    args = ap.parse_args()
    runs = args.runs.split(",")
    results = {}
    if "clock" in runs:
        _, found = run(args.out / "clock", None, "--no-takeoff", "--duration", str(args.hold_s + 5), timesync=True)
        found.pop("flight_csv")
        results["px4_clock_no_takeoff"] = found
    for name, extra in (("untouched", ()), ("no_switching", NO_SWITCHING)):
        if name not in runs:
            continue
        procs, found = run(args.out / name, args.speed, "--duration", str(args.hold_s + 10), *extra)
        found.update(hold_figures(procs, Path(found.pop("flight_csv"))), speed=args.speed)
        results[name] = found
    (args.out / "figures.json").write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
