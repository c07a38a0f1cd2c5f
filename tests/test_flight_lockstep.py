"""The control loop flying the simulator's physics on an injected clock: the issue's numbers."""

import dataclasses

import numpy as np
import pytest

from groundstation import config
from lockstep import Lockstep
from sim_bridge.params import load_config
from sim_bridge.scenario import Scenario

CFG = config.load()


def fly(scenario: str, cfg=CFG, sim=None, extra_s: float = 0.0):
    ls = Lockstep(cfg, sim or load_config(), Scenario.load(scenario))
    ls.take_off_and_settle()
    ls.run_until(ls.clock.origin_s + ls.scenario.end_s + extra_s)
    ls.land()
    return ls, ls.report()


@pytest.fixture(scope="module")
def push_flight():
    return fly("push_x")


def test_take_off_hover_land(push_flight):
    ls, r = push_flight
    assert r["takeoff_ok"] and r["landed_ok"]
    assert r["max_height_m"] == pytest.approx(1.0, abs=0.06)
    modes = [m for i, m in enumerate(ls.trace.mode) if i == 0 or ls.trace.mode[i - 1] != m]
    assert modes[:4] == ["idle", "takeoff", "calibrating", "position"]
    assert modes[-2:] == ["landing", "landed"]


def test_hover_thrust_is_identified(push_flight):
    ls, r = push_flight
    from sim_bridge.flight_controller import true_hover_thrust_norm

    assert r["hover_thrust_identified"] == pytest.approx(true_hover_thrust_norm(load_config()), abs=0.002)


def test_one_newton_push(push_flight):
    _, r = push_flight
    assert r["false_switches"] == 0
    assert len(r["interaction_intervals"]) == 1
    (delay,) = r["detect_delay_s"]
    assert delay <= CFG.switching.dwell_s + 0.2
    assert r["force_rms_error_n"] < 0.12  # on a vehicle unlike the model: rotor drag is not linear in v
    assert r["apparent_mass_kg"] == pytest.approx(0.5, rel=0.2)
    assert r["apparent_damping_ns_per_m"] == pytest.approx(0.5, rel=0.2)


def test_holds_after_release(push_flight):
    _, r = push_flight
    (push,) = r["pushes_s"]
    (inter,) = r["interaction_intervals"]
    assert inter[1] > push[1]  # left interaction after the release...
    assert inter[1] - push[1] < 3.0  # ...soon after it
    (hold,) = r["hold_drift"]
    assert hold["window_s"] >= 5.0
    assert hold["drift_m"] < 0.05


def test_sixty_seconds_of_hover_without_a_switch():
    ls, r = fly("hover")
    assert r["interaction_intervals"] == []
    assert r["hover_rms_m"] < 0.02


def test_another_vehicle_heavier_with_a_quadratic_thrust_curve():
    """Nothing here is tuned to the default simulator: a 1.6 kg vehicle (sim_bridge's `heavy`
    airframe at that mass and inertia) with a steeper thrust curve, its own motors, gains and a wrong
    MPC_THR_HOVER still hovers, is pushed and holds."""
    sim = load_config(airframe="heavy")
    sim = dataclasses.replace(sim, vehicle=dataclasses.replace(sim.vehicle, mass_kg=1.6, inertia_kg_m2=(0.04, 0.045, 0.07)))
    cfg = CFG.replace("vehicle", mass_kg=1.6, inertia_kg_m2=[0.04, 0.045, 0.07])
    ls, r = fly("push_x", cfg=cfg, sim=sim)
    assert r["takeoff_ok"] and r["landed_ok"]
    assert r["false_switches"] == 0 and len(r["interaction_intervals"]) == 1
    assert r["apparent_mass_kg"] == pytest.approx(0.5, rel=0.2)
    assert r["apparent_damping_ns_per_m"] == pytest.approx(0.5, rel=0.2)
    assert abs(r["hover_thrust_identified"] - sim.px4.MPC_THR_HOVER) > 0.05  # the vehicle's own hint was wrong


def test_feedforward_and_compensation_make_the_felt_dynamics_closer():
    plain = CFG.replace("controller", feedforward=False, force_compensation=False)
    _, r_plain = fly("push_x", cfg=plain)
    _, r_full = fly("push_x")
    err = lambda r: abs(r["apparent_mass_kg"] - 0.5) + abs(r["apparent_damping_ns_per_m"] - 0.5)  # noqa: E731
    assert err(r_full) < err(r_plain)


def test_mocap_loss_lands_on_dead_reckoning_when_configured():
    cfg = CFG.replace("safety", mocap_loss_action="offboard_land")
    ls = Lockstep(cfg, load_config(), None)
    ls.take_off_and_settle()
    ls.run_until(ls.t_s + 2.0)
    ls.mocap_on = False
    ls.run_until(ls.t_s + 15.0, stop=lambda s: s.loop.mode.value == "landed")
    assert ls.loop.mode.value == "landed"
    assert "no mocap pose" in ls.loop.failsafe_reason
    a = ls.trace.arrays()
    assert -a["p_true"][-1][2] < 0.01
    blind = a["t_s"] > a["t_s"][-1] - 3.0
    assert np.abs(a["v_true"][blind][:, 2]).max() < 1.5  # a slow, level descent, not a fall
    assert np.linalg.norm(a["p_true"][-1][:2]) < 0.5  # and not far from where the pose was lost


def test_a_steady_force_from_before_the_calibration_is_held_against_not_followed():
    # a tether (or a tilt the model does not know) pulling 0.25 N north all flight: the calibration
    # takes it as f̂'s offset, so the switching rule never sees a push, and the position loop goes on
    # cancelling it, so the hold stays on its point (uncancelled: 0.25 N / (m kp) = 8 cm off)
    ls = Lockstep(CFG, load_config(), Scenario.load("hover"))
    ls.manual_force_ned_n = np.array([0.25, 0.0, 0.0])
    ls.take_off_and_settle()
    assert abs(ls.loop.force_offset_ned_n[0] - 0.25) < 0.05
    start = len(ls.trace.t_s)
    ls.run_until(ls.t_s + 15.0)
    a = ls.trace.arrays()
    assert "interaction" not in set(a["mode"][start:])
    error_m = a["p_true"][start:, 0] - a["ref"][start:, 0]
    assert abs(error_m.mean()) < 0.02 and np.abs(a["ref"][start:, 0] - a["ref"][start, 0]).max() < 1e-9


def test_a_fleet_fits_its_identification_moves_a_frame_apart():
    """Vehicles that took off together end their identification moves on one tick: each sysid
    settles FIT_STAGGER_S longer than the one before, so a worker fits them a mocap frame apart."""
    from groundstation.loop import FIT_STAGGER_S

    fitted = {}
    for sysid in (1, 4):
        ls = Lockstep(config.load(overrides=[f"vehicle.sysid={sysid}"]), load_config())
        ls.take_off_and_settle()
        events = ls.loop.events
        start = next(t for t, text in events if text.startswith("identifying"))
        fitted[sysid] = next(t for t, text in events if text.startswith("identified")) - start
    assert fitted[4] - fitted[1] == pytest.approx(3 * FIT_STAGGER_S, abs=0.011)  # within one 100 Hz frame
