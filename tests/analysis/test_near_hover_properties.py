"""Separation holds for any physically sensible parameter set whose controller block is stable."""

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from groundstation import config
from groundstation.analysis.near_hover import SEPARATION_TOLERANCE_REL, analyse

BASE = config.load()


def log_uniform(lo, hi):
    return st.floats(np.log(lo), np.log(hi)).map(np.exp).map(float)


def around(value, factor=10.0):
    return log_uniform(value / factor, value * factor)


@st.composite
def configs(draw):
    e = BASE.estimator
    cfg = BASE.replace("vehicle", mass_kg=draw(log_uniform(0.2, 5.0)),
                       inertia_kg_m2=(0.025, draw(log_uniform(0.003, 0.2)), 0.03),
                       motor_time_constant_s=draw(log_uniform(0.005, 0.1)),
                       rate_time_constant_s=draw(log_uniform(0.01, 0.2)))
    cfg = cfg.replace("controller", position_time_constant_s=draw(log_uniform(0.3, 3.0)),
                      position_damping_ratio=draw(st.floats(0.4, 1.5)),
                      attitude_time_constant_s=draw(log_uniform(0.02, 0.5)),
                      feedforward=draw(st.booleans()), force_compensation=draw(st.booleans()))
    cfg = cfg.replace("estimator", position_noise_m=draw(around(e.position_noise_m)),
                      attitude_noise_rad=draw(around(e.attitude_noise_rad)),
                      accel_noise_m_s2=draw(around(e.accel_noise_m_s2)),
                      angular_accel_noise_rad_s2=draw(around(e.angular_accel_noise_rad_s2)),
                      force_noise_n_per_sqrt_s=draw(around(e.force_noise_n_per_sqrt_s)),
                      torque_noise_nm_per_sqrt_s=draw(around(e.torque_noise_nm_per_sqrt_s)))
    m_kg, d, k = draw(log_uniform(0.1, 5.0)), draw(log_uniform(0.05, 10.0)), draw(st.floats(0.0, 10.0))
    return cfg.replace("admittance", mass_kg=(m_kg,) * 3, damping_ns_per_m=(d,) * 3,
                       stiffness_n_per_m=(k,) * 3)


def well_separated(eigs, rel=1e-4):
    # two blocks sharing an eigenvalue, coupled by A_CL's off-diagonal blocks, make it defective:
    # then any eigen-solver is only √ε accurate there, whatever the structure
    gaps = np.abs(eigs[:, None] - eigs[None, :])
    np.fill_diagonal(gaps, np.inf)
    return np.min(gaps) > rel * np.max(np.abs(eigs))


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cfg=configs(), axis=st.sampled_from(["x", "z"]))
def test_separation_holds_for_stable_parameter_sets(cfg, axis):
    r = analyse(cfg, axis)
    assume(r.blocks[0].stability == "stable")
    assume(well_separated(r.closed_loop.eigenvalues))
    assert r.mismatch_rel < SEPARATION_TOLERANCE_REL
    assert r.construction_mismatch_rel < 1e-12
    assert r.blocks[2].stability == "stable"  # the steady-state filter is always stable
    assert r.blocks[1].stability in ("stable", "marginal (integrator)")
    assert not r.closed_loop.unstable
