"""FleetEstimator: a fleet's predict + pose update in one batched call, staged in each estimator,
against each one's own step and against filterpy's stock UKF."""

import copy

import numpy as np
import pytest

from bench.ukf import flight
from groundstation.estimation import ForceEstimator, StockUKF
from groundstation.estimation.batch import FleetEstimator

V = 5
STEPS = 300


def _rel(a, b, sigma=None):
    if sigma is not None:  # a covariance: relative to σ_i σ_j
        return float(np.max(np.abs(a - b) / np.outer(sigma, sigma)))
    return float(np.max(np.abs(a - b) / (np.abs(b) + 1e-3)))


def _fleet(cfg):
    """V estimators on V different flights; vehicle 2 is heavier, vehicle 3 has an identified drag
    and rate loop, vehicle 4 its own force noise: each vehicle's own parameters go into the batch."""
    flights = [flight(STEPS, seed=k) for k in range(V)]
    ests = []
    for k in range(V):
        vehicle, estimator = cfg.vehicle, cfg.estimator
        if k == 2:
            vehicle = cfg.replace("vehicle", mass_kg=1.6).vehicle
        if k == 4:
            estimator = cfg.replace("estimator", force_noise_n_per_sqrt_s=0.2).estimator
        e = ForceEstimator(vehicle, estimator)
        e.initialize(flights[k][0])
        if k == 3:
            e.set_drag([0.2, 0.25, 0.1])
            e.set_rate_time_constants([0.04, 0.05, 0.2])
        ests.append(e)
    return flights, ests


def test_each_staged_step_is_the_estimators_own_to_round_off(cfg):
    flights, ests = _fleet(cfg)
    fleet = FleetEstimator()
    worst = 0.0
    for step in range(STEPS):
        jobs = []
        for e, (_, rows) in zip(ests, flights):
            t, thrust, rates, pose, _ = rows[step]
            jobs.append((e, t, thrust, tuple(rates.tolist()), pose))
        own = [copy.deepcopy(e) for e in ests]
        assert fleet.prefuse(jobs) == V
        for e, o, (_, t, thrust, rates, pose) in zip(ests, own, jobs):
            o._staged = None
            expected = (o.predict(t, thrust, rates), o.update(pose))[1]
            e.predict(t, thrust, rates)
            got = e.update(pose)
            sigma = np.sqrt(np.diag(o._P))
            worst = max(worst, _rel(e._x, o._x), _rel(e._P, o._P, sigma), _rel(e._q_ref, o._q_ref),
                        abs(got.nis - expected.nis) / expected.nis, _rel(got.innovation, expected.innovation))
            assert e.t_s == o.t_s and e._thrust_eff_m_s2 == pytest.approx(o._thrust_eff_m_s2, rel=1e-14)
            e._x, e._P, e._q_ref = o._x, o._P, o._q_ref  # the next step again from the same state
    assert fleet.staged == V * STEPS and fleet.fallbacks == 0
    assert worst < 1e-12


def test_a_batched_flight_stays_equal_to_filterpy(cfg):
    """The bench's check (bench/ukf.py) for a fleet flown through the batch end to end."""
    flights, ests = _fleet(cfg)
    stock = StockUKF(cfg.vehicle, cfg.estimator)
    stock.initialize(flights[0][0])
    fleet = FleetEstimator()
    for step in range(STEPS):
        jobs = []
        for e, (_, rows) in zip(ests, flights):
            t, thrust, rates, pose, _ = rows[step]
            jobs.append((e, t, thrust, tuple(rates.tolist()), pose))
        fleet.prefuse(jobs)
        for e, t, thrust, rates, pose in jobs:
            e.predict(t, thrust, rates)
            e.update(pose)
        t, thrust, rates, pose, _ = flights[0][1][step]
        stock.predict(t, thrust, rates)
        stock.update(pose)
        sigma = np.sqrt(np.diag(stock.covariance))
        assert _rel(ests[0]._x, stock._x) < 1e-9 and _rel(ests[0]._P, stock._P, sigma) < 1e-9


def test_staging_is_only_a_cache(cfg):
    """Other inputs than the staged ones, or a state changed in between, compute as before."""
    flights, ests = _fleet(cfg)
    fleet = FleetEstimator()
    t, thrust, rates, pose, _ = flights[0][1][0]
    a, b = ests[0], ests[1]
    reference = copy.deepcopy(a)
    reference._staged = None
    fleet.prefuse([(a, t, thrust, tuple(rates.tolist()), pose), (b, t, thrust, tuple(rates.tolist()), pose)])
    a.predict(t, thrust + 0.5, rates)  # not what was staged
    a.update(pose)
    reference.predict(t, thrust + 0.5, rates)
    reference.update(pose)
    assert np.array_equal(a._x, reference._x) and np.array_equal(a._P, reference._P)
    # a state changed after staging: the staged step is not taken
    t, thrust, rates, pose, _ = flights[1][1][1]
    c = ests[2]
    fleet.prefuse([(b, t, thrust, tuple(rates.tolist()), pose), (c, t, thrust, tuple(rates.tolist()), pose)])
    b.shift_force(np.array([0.0, 0.0, 0.1]))
    reference_b = copy.deepcopy(b)
    reference_b._staged = None
    b.predict(t, thrust, rates)
    b.update(pose)
    reference_b.predict(t, thrust, rates)
    reference_b.update(pose)
    assert np.array_equal(b._x, reference_b._x)
