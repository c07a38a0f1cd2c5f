"""Per-step cost of the force estimator: filterpy's stock UKF against the project's ForceEstimator.

Both filters get identical inputs: a simulated 100 Hz hover flight (the simulator package's airframe
with its onboard flight controller, sim_bridge.flight_controller.Multicopter, flown by a simple hover
controller on the true state, with the external force and torque changing every 2 s so the force
states move), noisy mocap poses (0.5 mm, 0.1° per axis) and accelerometer samples half a period
before each pose (the simulator's ideal specific force plus 0.3 m/s²), all precomputed so that only
the filters are timed. Reports median and p99 of one predict+update per pose, without and with the
accelerometer (then one step is predict+update_imu+predict+update), the speed-up, and how far apart
the two filters end up.
`loop_step_cost` times the whole ControlLoop.step against the simulator on an injected clock.

    python -m bench.ukf [steps]
"""

from __future__ import annotations

import gc
import math
import sys
import time

import numpy as np

from groundstation import config, frames
from groundstation.estimation import ForceEstimator, ImuSample, StockUKF
from groundstation.loop import ControlLoop
from groundstation.types import LandedState, Mode, Pose, VehicleStatus
from sim_bridge.dynamics import Quadrotor, hover_rotor_speed_rad_s, quat_wxyz_from_matrix
from sim_bridge.flight_controller import Multicopter, true_hover_thrust_norm
from sim_bridge.mocap import MocapModel
from sim_bridge.params import load_config

RATE_HZ = 100.0
POSITION_SIGMA_M = 0.0005
ATTITUDE_SIGMA_RAD = math.radians(0.1)
ACCEL_SIGMA_M_S2 = 0.3
CHANGE_EVERY_STEPS = 200  # a new external force and torque, and a new hold point
TOLERANCE = 1e-9


def _hover_command(quad: Quadrotor, hold_ned_m: np.ndarray, yaw_rad: float) -> tuple[float, np.ndarray]:
    """(specific thrust m/s², body rates FRD) of a near-hover controller on the true state:
    position as a 2nd-order system (0.6 s, ζ = 0.8), attitude error decaying in 0.12 s."""
    t4, zeta, t3 = 0.6, 0.8, 0.12
    accel = (hold_ned_m - quad.position_ned_m) / t4**2 - 2.0 * zeta / t4 * quad.velocity_ned_m_s
    thrust_vec = frames.GRAVITY_M_S2 * frames.E3 - accel  # = c R e3
    c = float(np.linalg.norm(thrust_vec))
    r = quad.r_frd_to_ned
    z_body, z_want = r[:, 2], thrust_vec / c
    rates = r.T @ np.cross(z_body, z_want) / t3
    rates[2] += frames.wrap_pi(yaw_rad - math.atan2(r[1, 0], r[0, 0])) / 0.5
    return c * float(z_body @ z_want), rates


def flight(steps: int, seed: int = 0):
    """(first pose, [(t_s, thrust m/s², rates FRD, pose, IMU sample half a step earlier)] per step)
    of a simulated 100 Hz flight."""
    rng = np.random.default_rng(seed)
    sim = load_config(None)
    vehicle = Multicopter(sim, position_ned_m=(0.0, 0.0, -1.0), rotor_speed_rad_s=hover_rotor_speed_rad_s(sim.vehicle))
    quad = vehicle.quad
    hover = true_hover_thrust_norm(sim)

    def pose(t_s: float) -> Pose:
        q = np.array(quat_wxyz_from_matrix(quad.r_frd_to_ned.ravel()))
        noise = frames.quat_exp(rng.normal(0.0, ATTITUDE_SIGMA_RAD, 3))
        return Pose(t_s, quad.position_ned_m + rng.normal(0.0, POSITION_SIGMA_M, 3),
                    frames.quat_normalize(frames.quat_mul(q, noise)))

    first, rows, hold = pose(0.0), [], np.array([0.0, 0.0, -1.0])
    for k in range(1, steps + 1):
        t_s = k / RATE_HZ
        if k % CHANGE_EVERY_STEPS == 0:
            hold = np.array([0.0, 0.0, -1.0]) + rng.uniform(-0.5, 0.5, 3)
            quad.set_external(rng.normal(0.0, 1.0, 3), rng.normal(0.0, 0.005, 3))
        thrust, rates = _hover_command(quad, hold, yaw_rad=0.5 * t_s)
        vehicle.set_setpoint(hover * thrust / frames.GRAVITY_M_S2, rates)  # thrust as the hover fraction
        vehicle.advance(0.5 / RATE_HZ)
        imu = ImuSample(t_s - 0.5 / RATE_HZ, quad.specific_force_frd_m_s2 + rng.normal(0.0, ACCEL_SIGMA_M_S2, 3))
        vehicle.advance(0.5 / RATE_HZ)
        rows.append((t_s, thrust, rates, pose(t_s), imu))
    return first, rows


def _fly(estimator, first, rows, imu: bool):
    """(seconds per pose step, means (steps, 19), covariances (steps, 18, 18)); a pose step is
    predict+update, with `imu` predict+update_imu to the sample first."""
    estimator.initialize(first)
    step_s, means, covs = np.empty(len(rows)), [], []
    gc.collect()
    gc.disable()  # a collection inside a timed step would be the collector's cost, not the filter's
    try:
        for i, (t_s, thrust, rates, pose, sample) in enumerate(rows):
            start = time.perf_counter()
            if imu:
                estimator.predict(sample.t_s, thrust, rates)
                estimator.update_imu(sample)
            estimator.predict(t_s, thrust, rates)
            estimator.update(pose)
            step_s[i] = time.perf_counter() - start
            s = estimator.state()
            means.append(np.concatenate((s.position_ned_m, s.velocity_ned_m_s, s.rates_frd_rad_s,
                                         s.q_frd_to_ned, s.force_ned_n, s.torque_frd_nm)))
            covs.append(estimator.covariance)
    finally:
        gc.enable()
    return step_s, np.array(means), np.array(covs)


def run(steps: int = 2000) -> dict:
    """Both filters over the same `steps`-step flight, without and with the accelerometer: timings
    (ms) and their largest difference (max_rel_diff_*: the worse of the two runs)."""
    cfg = config.load()
    first, rows = flight(steps)
    out = {"steps": steps}
    diffs = []  # (mean, covariance) per run
    for suffix, imu in (("", False), ("_imu", True)):
        t_a, x_a, P_a = _fly(StockUKF(cfg.vehicle, cfg.estimator), first, rows, imu)
        t_b, x_b, P_b = _fly(ForceEstimator(cfg.vehicle, cfg.estimator), first, rows, imu)
        sigma = np.sqrt(np.einsum("kii->ki", P_a))
        # means relative to their size (floored at 1e-3 so zero states don't divide by zero),
        # covariances relative to σ_i σ_j, so metres, radians and newtons all count alike
        mean_diff = float(np.max(np.abs(x_b - x_a) / (np.abs(x_a) + 1e-3)))
        cov_diff = float(np.max(np.abs(P_b - P_a) / np.einsum("ki,kj->kij", sigma, sigma)))
        diffs.append((mean_diff, cov_diff))
        ms_a, ms_b = t_a * 1e3, t_b * 1e3
        out.update({
            f"stock{suffix}_median_ms": float(np.median(ms_a)),
            f"stock{suffix}_p99_ms": float(np.percentile(ms_a, 99)),
            f"project{suffix}_median_ms": float(np.median(ms_b)),
            f"project{suffix}_p99_ms": float(np.percentile(ms_b, 99)),
            f"max_rel_diff_mean{suffix or '_pose'}": mean_diff,
            f"max_rel_diff_cov{suffix or '_pose'}": cov_diff,
        })
    out["ukf_speedup"] = out["stock_median_ms"] / out["project_median_ms"]
    out["ukf_speedup_imu"] = out["stock_imu_median_ms"] / out["project_imu_median_ms"]
    out["max_rel_diff_mean"] = max(d[0] for d in diffs)  # the worse of the two: the target's
    out["max_rel_diff_cov"] = max(d[1] for d in diffs)
    out["equal"] = bool(out["max_rel_diff_mean"] <= TOLERANCE and out["max_rel_diff_cov"] <= TOLERANCE)
    return out


def loop_step_cost(steps: int = 2000, seed: int = 0, idle_s: float = 0.0) -> dict:
    """Median and p99 (ms) of one ControlLoop.step, flown against the simulator on an injected
    clock as tests/lockstep.py does: take off, then `steps` ticks holding position, with a push of
    a few newtons now and then so the admittance mode runs too. With `idle_s` the process sleeps
    that long before each timed tick, as the daemon's CPU idles between two mocap frames."""
    cfg, sim = config.load(), load_config(None)
    rng = np.random.default_rng(seed)
    vehicle_model, mocap, loop = Multicopter(sim), MocapModel(sim.mocap), ControlLoop(cfg)
    quad = vehicle_model.quad
    loop.set_hover_thrust(0.0, sim.px4.MPC_THR_HOVER, "MPC_THR_HOVER")
    vehicle = VehicleStatus(connected=True, armed=True, flight_mode="OFFBOARD",
                            landed_state=LandedState.ON_GROUND)
    pending, tick_s = [], []
    timed = [False]

    def tick(pose, t_s):
        vehicle.landed_state = LandedState.ON_GROUND if quad.on_ground else LandedState.IN_AIR
        if idle_s and timed[0]:
            time.sleep(idle_s)
        start = time.perf_counter()
        cmd = loop.step(pose, t_s, vehicle)
        if timed[0]:
            tick_s.append(time.perf_counter() - start)
        armed = loop.mode not in (Mode.IDLE, Mode.LANDED)
        landed = quad.on_ground and cmd.thrust_norm <= sim.autopilot.landed_thrust_norm
        vehicle_model.set_setpoint(cmd.thrust_norm, cmd.rates_frd_rad_s if armed else None, landed)

    def fly_until(stop, limit_s):
        last_tick = quad.t_s
        end = quad.t_s + limit_s
        while quad.t_s < end and not stop():
            vehicle_model.step()
            t_s = quad.t_s
            if mocap.due(t_s):
                f = mocap.capture(t_s, quad.position_ned_m, quad.r_frd_to_ned)
                pending.append((f.send_t_s, Pose(f.capture_t_s, np.array(f.position_ned_m),
                                                 np.array(f.quat_wxyz), "quad1")))
            while pending and pending[0][0] <= t_s + 1e-9:
                tick(pending.pop(0)[1], t_s)
                last_tick = t_s
            if t_s - last_tick >= 0.015:  # the runtime's watchdog tick
                tick(None, t_s)
                last_tick = t_s

    fly_until(lambda: False, 0.5)
    loop.takeoff(quad.t_s)
    fly_until(lambda: loop.mode == Mode.POSITION, 20.0)
    if loop.mode != Mode.POSITION:
        raise RuntimeError(f"the lockstep flight did not reach position hold ({loop.mode})")
    timed[0] = True
    gc.collect()
    gc.disable()
    try:
        while len(tick_s) < steps:
            push = rng.normal(0.0, 2.0, 3) if rng.uniform() < 0.5 else np.zeros(3)
            quad.set_external(push)
            fly_until(lambda: len(tick_s) >= steps, 1.5)
            quad.set_external(np.zeros(3))
            fly_until(lambda: len(tick_s) >= steps, 1.5)
    finally:
        gc.enable()
    ms = np.array(tick_s[:steps]) * 1e3
    return {"steps": steps, "loop_median_ms": float(np.median(ms)),
            "loop_p99_ms": float(np.percentile(ms, 99))}


def table(result: dict) -> str:
    """The result of run() (and of loop_step_cost, merged in) as a small aligned text table."""
    r = result
    rows = [("filter, per pose", "median ms", "p99 ms"),
            ("StockUKF (filterpy)", f"{r['stock_median_ms']:.3f}", f"{r['stock_p99_ms']:.3f}"),
            ("ForceEstimator", f"{r['project_median_ms']:.3f}", f"{r['project_p99_ms']:.3f}"),
            ("StockUKF + 1 IMU update", f"{r['stock_imu_median_ms']:.3f}", f"{r['stock_imu_p99_ms']:.3f}"),
            ("ForceEstimator + 1 IMU update", f"{r['project_imu_median_ms']:.3f}", f"{r['project_imu_p99_ms']:.3f}")]
    if "loop_median_ms" in r:
        rows.append(("ControlLoop.step", f"{r['loop_median_ms']:.3f}", f"{r['loop_p99_ms']:.3f}"))
    if "record_mean_ms" in r:  # bench.recording: the input log, per tick (its mean includes the flushes)
        rows.append(("input log, per tick (mean)", f"{r['record_mean_ms']:.4f}", f"{r['record_p99_ms']:.4f}"))
    w0, w1, w2 = (max(len(row[i]) for row in rows) for i in range(3))
    lines = [f"{a:<{w0}}  {b:>{w1}}  {c:>{w2}}" for a, b, c in rows]
    lines.insert(1, "-" * len(lines[0]))
    lines += [
        "",
        f"steps                     {r['steps']}",
        f"speed-up (median)         {r['ukf_speedup']:.1f}x, with IMU {r['ukf_speedup_imu']:.1f}x",
        f"max rel. diff, mean       {r['max_rel_diff_mean_pose']:.2e}, with IMU {r['max_rel_diff_mean_imu']:.2e}",
        f"max rel. diff, covariance {r['max_rel_diff_cov_pose']:.2e}, with IMU {r['max_rel_diff_cov_imu']:.2e}",
        f"equal (<= {TOLERANCE:g})          {'yes' if r['equal'] else 'NO'}",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    steps = int(argv[0]) if argv else 2000
    print(f"filtering a {steps}-step flight with both filters ...", flush=True)
    result = run(steps)
    print(f"timing {steps} ControlLoop.step ticks against the simulator ...", flush=True)
    result.update({k: v for k, v in loop_step_cost(steps).items() if k != "steps"})
    print(table(result))

if __name__ == "__main__":
    main()
