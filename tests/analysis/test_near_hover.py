"""Near-hover model: separation on the defaults, closed forms of the blocks, the CARE, (29)'s signs."""

import numpy as np
import pytest

from groundstation import config
from groundstation.analysis import spectrum as sp
from groundstation.analysis.near_hover import (SEPARATION_TOLERANCE_REL, analyse, closed_loop_original,
                                               coordinate_change)

CFG = config.load()
UNSTABLE_CASCADE = ["controller.attitude_time_constant_s=1.0", "controller.position_time_constant_s=0.3"]


def close_spectra(a, b, rel=1e-9):
    _, worst_rel = sp.mismatch(np.asarray(a, complex), np.asarray(b, complex))
    return worst_rel < rel


@pytest.mark.parametrize("axis", ["x", "z"])
def test_separation_holds_on_the_defaults(axis):
    r = analyse(CFG, axis)
    assert r.mismatch_rel < SEPARATION_TOLERANCE_REL
    assert r.construction_mismatch_rel < 1e-12
    assert r.separation_holds
    assert not r.closed_loop.unstable
    assert [b.stability for b in r.blocks] == ["stable", "marginal (integrator)", "stable"]
    assert r.closed_loop.stability == "marginal (integrator)"
    n = len(r.plant.state_names)
    assert r.A_CL.shape == (2 * n + 3, 2 * n + 3)


@pytest.mark.parametrize("axis", ["x", "z"])
def test_independent_construction_agrees(axis):
    r = analyse(CFG, axis)
    T = coordinate_change(r.plant.A.shape[0])
    np.testing.assert_allclose(T @ T, np.eye(T.shape[0]))
    direct = T @ closed_loop_original(r.plant, r.controller, r.filter, r.admittance) @ T
    np.testing.assert_allclose(direct, r.A_CL, rtol=0, atol=1e-12 * np.max(np.abs(r.A_CL)))


def test_papers_printed_sign_of_b_ad_contradicts_the_derivation_but_not_the_eigenvalues():
    r = analyse(CFG, "x")
    n = r.plant.A.shape[0]
    printed = r.A_CL.copy()
    printed[n:n + 2, -1:] = -r.admittance.B_ad  # (29) as printed: −B_ad in the (ξ_r, f̂) block
    T = coordinate_change(n)
    direct = T @ closed_loop_original(r.plant, r.controller, r.filter, r.admittance) @ T
    assert np.max(np.abs(printed - direct)) == pytest.approx(2.0 / CFG.admittance.mass_kg[0])
    assert close_spectra(np.linalg.eigvals(printed), r.closed_loop.eigenvalues)


def test_without_feedforward_and_compensation_a_cl_has_the_papers_blocks():
    cfg = CFG.replace("controller", feedforward=False, force_compensation=False)
    r = analyse(cfg, "x")
    n = r.plant.A.shape[0]
    p, ctl, adm = r.plant, r.controller, r.admittance
    kp = 1.0 / cfg.controller.position_time_constant_s**2
    K2 = kp * p.u_per_accel
    np.testing.assert_allclose(r.A_CL[:n, n:n + 2], p.B @ (K2 * adm.C_ad))  # B K2 C_ad
    np.testing.assert_array_equal(r.A_CL[:n, -1], 0.0)
    np.testing.assert_allclose(r.A_CL[:n, n + 2:2 * n + 2], -p.B @ ctl.K1)
    np.testing.assert_allclose(r.A_CL[n + 2:2 * n + 2, -1:], -p.A_K1)
    np.testing.assert_allclose(r.A_CL[-1:, n + 2:2 * n + 2], r.filter.L2 @ p.C)
    assert r.separation_holds


def test_papers_filter_matrix_25_is_similar_to_the_error_block():
    r = analyse(CFG, "x")
    n = r.plant.A.shape[0]
    paper = r.filter.A_K - r.filter.L @ r.filter.C_K  # [[A − L1C, A_K1], [−L2C, 0]]
    np.testing.assert_allclose(paper[:n, :n], r.plant.A - r.filter.L1 @ r.plant.C)
    np.testing.assert_allclose(paper[:n, n:], r.plant.A_K1)
    np.testing.assert_allclose(paper[n:, :n], -r.filter.L2 @ r.plant.C)
    S = np.diag([1.0] * n + [-1.0])
    np.testing.assert_allclose(S @ paper @ S, r.A_CL[n + 2:, n + 2:], atol=1e-12)


def _position_polynomial(cfg):
    c = cfg.controller
    return [1.0, 2 * c.position_damping_ratio / c.position_time_constant_s,
            1.0 / c.position_time_constant_s**2]


def test_controller_block_matches_its_characteristic_polynomial():
    # x: θ̇ = u/(T1T2 s² + T2 s + 1), u = (θ_r − θ)/T3, gθ_r = −(kd s + kp)x, s²x = gθ
    t1, t2 = CFG.vehicle.motor_time_constant_s, CFG.vehicle.rate_time_constant_s[1]  # pitch
    t3 = CFG.controller.attitude_time_constant_s
    _, kd, kp = _position_polynomial(CFG)
    px = [t1 * t2 * t3, t2 * t3, t3, 1.0, kd, kp]
    assert close_spectra(analyse(CFG, "x").blocks[0].eigenvalues, np.roots(px))
    # z: s²z = −δc, (T1 s + 1)δc = (kd s + kp)z
    pz = [t1, 1.0, kd, kp]
    assert close_spectra(analyse(CFG, "z").blocks[0].eigenvalues, np.roots(pz))


@pytest.mark.parametrize("axis", ["x", "z"])
def test_fast_inner_loops_leave_the_designed_position_poles(axis):
    cfg = CFG.replace("vehicle", motor_time_constant_s=1e-4, rate_time_constant_s=1e-4)
    cfg = cfg.replace("controller", attitude_time_constant_s=0.01, position_time_constant_s=3.0)
    eigs = analyse(cfg, axis).blocks[0].eigenvalues
    slow = eigs[np.argsort(np.abs(eigs))[:2]]
    design = np.roots(_position_polynomial(cfg))
    assert close_spectra(slow, design, rel=1e-2)


def test_admittance_block_closed_forms():
    r = analyse(CFG, "x")
    m_kg, d = CFG.admittance.mass_kg[0], CFG.admittance.damping_ns_per_m[0]
    np.testing.assert_allclose(np.sort(r.blocks[1].eigenvalues.real), [-d / m_kg, 0.0], atol=1e-15)
    assert r.blocks[1].slowest_time_constant_s == pytest.approx(m_kg / d)
    cfg = CFG.replace("admittance", mass_kg=(0.5, 0.5, 2.0), damping_ns_per_m=(0.5, 0.5, 1.0),
                      stiffness_n_per_m=(0.0, 0.0, 8.0))
    blk = analyse(cfg, "z").blocks[1]
    assert close_spectra(blk.eigenvalues, np.roots([2.0, 1.0, 8.0]))
    assert blk.stability == "stable"
    assert blk.damping_ratios == pytest.approx((1.0 / (2 * np.sqrt(2.0 * 8.0)),))


@pytest.mark.parametrize("d, k, expected", [(0.0, 0.0, "unstable"), (0.0, 4.0, "marginal (undamped)"),
                                            (0.5, 0.0, "marginal (integrator)")])
def test_admittance_on_the_axis(d, k, expected):
    cfg = CFG.replace("admittance", damping_ns_per_m=(d, 0.5, 0.5), stiffness_n_per_m=(k, 0.0, 0.0))
    r = analyse(cfg, "x")
    assert r.blocks[1].stability == expected
    assert r.closed_loop.stability == expected
    assert r.closed_loop.unstable == (expected == "unstable")


@pytest.mark.parametrize("axis", ["x", "z"])
def test_steady_state_kalman_gain_solves_the_care(axis):
    kf = analyse(CFG, axis).filter
    P, A, C = kf.P, kf.A_K, kf.C_K
    np.testing.assert_allclose(P, P.T, atol=1e-12 * np.max(np.abs(P)))
    assert np.min(np.linalg.eigvalsh(P)) > -1e-12 * np.max(np.abs(P))
    residual = -P @ C.T @ np.linalg.solve(kf.R, C @ P) + A @ P + P @ A.T + kf.Q_K  # (18)
    assert np.max(np.abs(residual)) < 1e-8 * np.max(np.abs(kf.Q_K))
    np.testing.assert_allclose(kf.L, P @ C.T @ np.linalg.inv(kf.R))  # (17)
    assert np.all(np.linalg.eigvals(A - kf.L @ C).real < 0)


def test_vertical_filter_leaves_the_noise_free_thrust_lag_alone():
    r = analyse(CFG, "z")
    np.testing.assert_allclose(r.filter.L[2], 0.0, atol=1e-12)
    assert np.min(np.abs(r.blocks[2].eigenvalues + 1.0 / CFG.vehicle.motor_time_constant_s)) < 1e-9


def test_slow_attitude_loop_makes_the_cascade_unstable():
    cfg = config.load(None, UNSTABLE_CASCADE)  # valid keys, but T3 = 1 s is too slow for T4 = 0.3 s
    r = analyse(cfg, "x")
    assert r.blocks[0].unstable and r.closed_loop.unstable
    assert not r.blocks[2].unstable
    assert r.closed_loop.max_real_per_s > 0.4
    assert r.blocks[0].slowest_time_constant_s is None
    assert min(r.blocks[0].damping_ratios) < 0
    assert r.mismatch_rel < SEPARATION_TOLERANCE_REL  # separation does not care about stability
