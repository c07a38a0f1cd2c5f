"""Per-step cost of the force estimator: filterpy's stock UKF against the batched ForceEstimator.

Both filters get identical inputs (a simulated 100 Hz flight with noisy mocap poses, precomputed so
only the filters are timed). Prints median and p99 of one predict+update, the speed-up, and how far
apart the two filters end up. Run: .venv/bin/python bench/bench_ukf.py [steps]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from groundstation import config
from groundstation.estimation import ForceEstimator, StockUKF

RATE_HZ = 100.0
TRUTH_DIR = Path(__file__).resolve().parents[1] / "tests" / "estimation"


def flight(cfg, steps: int, rng: np.random.Generator):
    """(t_s, thrust m/s², rates FRD rad/s, pose) per step from the test suite's truth model."""
    sys.path.insert(0, str(TRUTH_DIR))
    from quadrotor_truth import Quadrotor, hover_command  # the tests' independent rigid body

    vehicle = Quadrotor.from_config(cfg.vehicle)
    first = vehicle.pose(0.0, rng, 0.0005, np.deg2rad(0.1))
    rows, hold = [], np.zeros(3)
    for k in range(1, steps + 1):
        t_s = k / RATE_HZ
        if k % 200 == 0:
            hold = rng.uniform(-0.5, 0.5, 3)
            vehicle.force_ned_n = rng.normal(0.0, 1.0, 3)
        thrust, rates = hover_command(vehicle, hold, yaw_rad=0.5 * t_s)
        vehicle.step(1.0 / RATE_HZ, thrust, rates, substeps=1)
        rows.append((t_s, thrust, rates, vehicle.pose(t_s, rng, 0.0005, np.deg2rad(0.1))))
    return first, rows


def run(estimator, first, rows):
    estimator.initialize(first)
    step_s, means, covs = [], [], []
    for t_s, thrust, rates, pose in rows:
        start = time.perf_counter()
        estimator.predict(t_s, thrust, rates)
        estimator.update(pose)
        step_s.append(time.perf_counter() - start)
        s = estimator.state()
        means.append(np.concatenate((s.position_ned_m, s.velocity_ned_m_s, s.rates_frd_rad_s,
                                     s.q_frd_to_ned, s.force_ned_n, s.torque_frd_nm)))
        covs.append(estimator.covariance)
    return np.array(step_s), np.array(means), np.array(covs)


def main() -> None:
    steps = int(sys.argv[1]) if len(sys.argv) > 1 else 2000
    cfg = config.load()
    first, rows = flight(cfg, steps, np.random.default_rng(0))
    results = {}
    for cls in (StockUKF, ForceEstimator):
        results[cls.__name__] = run(cls(cfg.vehicle, cfg.estimator), first, rows)
        step_s = results[cls.__name__][0] * 1e3
        print(f"{cls.__name__:>15}: {steps} steps, median {np.median(step_s):.3f} ms, "
              f"p99 {np.percentile(step_s, 99):.3f} ms per predict+update")
    (t_a, x_a, P_a), (t_b, x_b, P_b) = results["StockUKF"], results["ForceEstimator"]
    print(f"speed-up (median): {np.median(t_a) / np.median(t_b):.1f}x")
    sigma = np.sqrt(np.einsum("kii->ki", P_a))
    # means relative to their size (floored at 1e-3 so zero states don't divide by zero),
    # covariances relative to σ_i σ_j, so metres, radians and newtons all count alike
    mean_diff = np.max(np.abs(x_b - x_a) / (np.abs(x_a) + 1e-3))
    cov_diff = np.max(np.abs(P_b - P_a) / np.einsum("ki,kj->kij", sigma, sigma))
    print(f"max relative difference over all steps: mean {mean_diff:.2e}, covariance {cov_diff:.2e}")


if __name__ == "__main__":
    main()
