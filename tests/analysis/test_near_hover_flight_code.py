"""The analysis uses the flight code's laws and numbers: its gains are the flight controller and
admittance linearised about hover (central differences), its noise intensities the flight filter's."""

import numpy as np
import pytest

from groundstation import config, frames
from groundstation.analysis.near_hover import analyse
from groundstation.control.admittance import Admittance
from groundstation.control.position import PositionController, Reference
from groundstation.estimation import layout, model

CFG = config.load()
STEP = 1e-6
HOVER_NED_M = np.array([0.0, 0.0, -1.0])
FLAGS = [(True, True), (True, False), (False, True), (False, False)]


def flight_u(cfg, axis, d):
    """The flight controller's u about hover, with `d` the perturbations by name.

    x: u = θ̇_cmd = −(FRD pitch rate), θ = −(FRD pitch);  z: u = δc_cmd = thrust − g."""
    i = 0 if axis == "x" else 2
    e = np.eye(3)[i]
    ctl = PositionController(cfg.controller)
    ref = Reference(HOVER_NED_M + d.get("x_r", 0.0) * e, d.get("v_r", 0.0) * e, d.get("a_r", 0.0) * e, 0.0)
    q = frames.quat_from_euler(0.0, -d.get("theta", 0.0), 0.0)
    out = ctl.update(ref, HOVER_NED_M + d.get("x", 0.0) * e, d.get("v", 0.0) * e, q,
                     d.get("f", 0.0) * e, cfg.vehicle.mass_kg)
    return -out.rates_frd_rad_s[1] if axis == "x" else out.thrust_m_s2 - frames.GRAVITY_M_S2


def derivative(fn, name):
    return (fn({name: STEP}) - fn({name: -STEP})) / (2 * STEP)


def flight_reference_accel(cfg, axis, x_r=0.0, v_r=0.0, f=0.0):
    """The admittance's ẍ_r (what the controller's feedforward reads), as control/admittance.py has it."""
    i = 0 if axis == "x" else 2
    e = np.eye(3)[i]
    adm = Admittance(cfg.admittance)
    adm.reset(x_r * e)
    adm.velocity_ned_m_s = v_r * e
    adm.admit(1e-3, f * e, Reference(np.zeros(3), np.zeros(3), np.zeros(3), 0.0))
    return adm.accel_ned_m_s2[i]


@pytest.mark.parametrize("axis", ["x", "z"])
@pytest.mark.parametrize("feedforward, compensation", FLAGS)
def test_controller_gains_are_the_flight_controller_linearised(axis, feedforward, compensation):
    cfg = CFG.replace("controller", feedforward=feedforward, force_compensation=compensation)
    cfg = cfg.replace("admittance", stiffness_n_per_m=(2.0, 2.0, 2.0))  # so K shows in K_ref
    r = analyse(cfg, axis)
    u = lambda d: flight_u(cfg, axis, d)  # noqa: E731
    k1 = np.zeros(r.controller.K1.shape[1])
    k1[:2] = derivative(u, "x"), derivative(u, "v")
    if axis == "x":
        k1[2] = derivative(u, "theta")
    np.testing.assert_allclose(r.controller.K1[0], k1, rtol=1e-6, atol=1e-6)

    # the reference enters directly and, through the acceleration feedforward, via the admittance
    du_da = derivative(u, "a_r")
    da_dx = (flight_reference_accel(cfg, axis, x_r=1.0) - flight_reference_accel(cfg, axis)) / 1.0
    da_dv = (flight_reference_accel(cfg, axis, v_r=1.0) - flight_reference_accel(cfg, axis)) / 1.0
    da_df = (flight_reference_accel(cfg, axis, f=1.0) - flight_reference_accel(cfg, axis)) / 1.0
    k_ref = [derivative(u, "x_r") + du_da * da_dx, derivative(u, "v_r") + du_da * da_dv]
    np.testing.assert_allclose(r.controller.K_ref[0], k_ref, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(r.controller.K_f[0, 0], derivative(u, "f") + du_da * da_df,
                               rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("axis", ["x", "z"])
def test_admittance_block_is_the_flight_admittance(axis):
    cfg = CFG.replace("admittance", mass_kg=(0.4, 0.5, 0.7), damping_ns_per_m=(0.3, 0.5, 1.1),
                      stiffness_n_per_m=(1.5, 0.0, 2.5))
    adm = analyse(cfg, axis).admittance
    base = flight_reference_accel(cfg, axis)
    row = [flight_reference_accel(cfg, axis, x_r=1.0) - base, flight_reference_accel(cfg, axis, v_r=1.0) - base]
    np.testing.assert_allclose(adm.A_ad[1], row, rtol=1e-12)
    np.testing.assert_allclose(adm.B_ad[1, 0], flight_reference_accel(cfg, axis, f=1.0) - base, rtol=1e-12)


def test_noise_intensities_are_the_flight_filters():
    dt_s = 0.01
    q_flight = model.process_noise(dt_s, CFG.estimator)  # one step: intensity · dt on the rates
    kx, kz = analyse(CFG, "x").filter, analyse(CFG, "z").filter
    vel, rates, force = (np.diag(q_flight)[s][0] / dt_s for s in (layout.VEL, layout.RATES, layout.FORCE))
    assert kx.Q_K[1, 1] == pytest.approx(vel) and kz.Q_K[1, 1] == pytest.approx(vel)
    assert kx.Q_K[3, 3] == pytest.approx(rates)
    assert kx.Q_K[-1, -1] == pytest.approx(force) and kz.Q_K[-1, -1] == pytest.approx(force)
    # R_c = σ² · (mocap period): the flight filter's per-frame σ²
    e = CFG.estimator
    np.testing.assert_allclose(np.diag(kx.R), np.array([e.position_noise_m, e.attitude_noise_rad]) ** 2 * 0.01)
