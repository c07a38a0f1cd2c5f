"""Every simulated airframe flown by the ground station, lockstep: none of them is the estimator's
model (motors with a lag and thrust ∝ ω², PX4's THR_MDL_FAC curve, a PID rate loop, rotor drag, a
mass and inertia of their own), so what holds here holds on a vehicle unlike the model. The ground
station is told each one's mass and inertia, as a user who weighed it; the rest it identifies.

One push (push_x: 1 N north for 2 s). The full table, fig4's four pushes with and without the
accelerometer and with a wrong mass, is bench/felt.py's (docs/felt_dynamics.md)."""

import numpy as np
import pytest
from demo_helpers import scenario_config, true_values
from groundstation.loop import ControlLoop
from lockstep import Lockstep

from sim_bridge import airframes
from sim_bridge.params import load_config
from sim_bridge.scenario import Scenario

HOLD_AFTER_S = 2.5  # after the switch back to position mode: braked, and holding


@pytest.fixture(scope="module", params=airframes.names())
def flown(request):
    sim = load_config(airframe=request.param)
    ls = Lockstep(scenario_config("push_x", request.param), sim, Scenario.load("push_x"))
    ls.take_off_and_settle()
    ls.run_until(ls.clock.origin_s + 18.0)
    ls.land()
    return request.param, ls, true_values(sim)


def test_the_ground_station_identifies_what_it_was_not_told(flown):
    name, ls, true = flown
    ident = ls.loop.identified
    assert ls.loop.hover_thrust == pytest.approx(true["hover"], abs=0.01), name
    assert ls.loop.thrust.gain_m_s2(ls.loop.hover_thrust) == pytest.approx(true["gain"], rel=0.05), name
    drag = ident.drag_ns_per_m
    assert drag[0] == pytest.approx(true["drag_xy"], rel=0.15) and drag[1] == pytest.approx(true["drag_xy"], rel=0.15), name
    # the dead time the roll/pitch fit found is the estimator's command delay from then on
    delay = ident.command_delay_s
    assert 0.0 <= delay <= 0.06 and min(ident.rate_delays_s[:2]) <= delay <= max(ident.rate_delays_s[:2]), name
    assert any(text.startswith(f"command delay {delay * 1e3:.0f} ms") for _, text in ls.loop.events), name


# what each airframe is held to: the targets (felt M and D within 10 %, the hold point within
# 0.03 m off the push's axis) on every airframe, but the heavy one's hold height, which a sideways push
# lifts by 3-4 cm (f̂ reads -0.06 N vertical while it leans, of the 1 N push). The body rate commanded about a switch: 0.5 rad/s is
# the PX4 issue's bound (these fly 0.41-0.54; the entry's old blend asked 0.9-1.0); a vehicle lighter
# than M must lean into a growing push as fast as it grows (small: 1.1 rad/s for push_x's 0.2 s
# ramp), which is the push's doing, not the switch's
TOLERANCE = {  # felt M, felt D (relative), hold-point change off the push's axis (m), switch body rate (rad/s)
    "quad": (0.10, 0.10, 0.03, 0.55),
    "small": (0.10, 0.10, 0.03, 1.5),
    "heavy": (0.10, 0.10, 0.05, 0.55),
    "iris": (0.10, 0.10, 0.03, 0.55),
}


def test_the_push_is_felt_as_the_admittance_and_nothing_else_moves(flown):
    name, ls, _ = flown
    rel_m, rel_d, off_axis_m, switch_rate = TOLERANCE[name]
    r = ls.report()
    assert r["takeoff_ok"] and r["landed_ok"], name
    assert r["false_switches"] == 0 and len(r["interaction_intervals"]) == 1, name
    assert r["detect_delay_s"][0] <= 0.3 + 0.1, name  # the dwell + 0.1 s after the true force crossed 0.3 N
    assert r["apparent_mass_kg"] == pytest.approx(0.5, rel=rel_m), name
    assert r["apparent_damping_ns_per_m"] == pytest.approx(0.5, rel=rel_d), name
    a = ls.trace.arrays()
    t, mode, ref = a["t_s"], a["mode"], a["ref"]
    inter = np.flatnonzero(mode == "interaction")
    before = ref[inter[0] - 1]
    after = ref[np.searchsorted(t, t[inter[-1]] + HOLD_AFTER_S)]
    assert after[0] - before[0] > 1.0, name  # carried north ...
    assert abs(after[2] - before[2]) <= off_axis_m and abs(after[1] - before[1]) <= off_axis_m, name  # ... only
    assert max(r["switch_max_body_rate_rad_s"]) <= switch_rate, name


def test_auto_feeds_the_jerk_forward_on_a_vehicle_lighter_than_m_and_brings_it_nearer_the_admittance():
    """`[controller] jerk_feedforward = "auto"`: on the 250 g airframe (lighter than M = 0.5 kg) the
    push carries the vehicle ahead of eq. (3) while the attitude loop turns it, and the position
    loop then pulls it back (felt D ~25 % high); fed the jerk of what it asks, it turns at once.
    A vehicle heavier than M flies without it."""
    def felt_error(mode: str) -> tuple[float, dict, bool]:
        cfg = scenario_config("push_x", "small").replace("controller", jerk_feedforward=mode)
        ls = Lockstep(cfg, load_config(airframe="small"), Scenario.load("push_x"))
        ls.take_off_and_settle()
        ls.run_until(ls.clock.origin_s + 18.0)
        ls.land()
        r = ls.report()
        assert r["false_switches"] == 0 and len(r["interaction_intervals"]) == 1
        return abs(r["apparent_mass_kg"] - 0.5) + abs(r["apparent_damping_ns_per_m"] - 0.5), r, ls.loop.jerk_feedforward_on

    off, r_off, was_on = felt_error("off")
    assert not was_on
    auto, r_auto, was_on = felt_error("auto")
    assert was_on
    print("felt D off / auto:", r_off["apparent_damping_ns_per_m"], r_auto["apparent_damping_ns_per_m"])
    assert auto < 0.6 * off, (r_off["apparent_damping_ns_per_m"], r_auto["apparent_damping_ns_per_m"])
    assert r_auto["apparent_damping_ns_per_m"] == pytest.approx(0.5, rel=0.10)
    assert r_auto["apparent_mass_kg"] == pytest.approx(0.5, rel=0.10)
    heavier = ControlLoop(scenario_config("push_x", "quad"))
    assert not heavier.jerk_feedforward_on
    assert any(text.startswith("jerk feed-forward off: the vehicle (1.08 kg) is not lighter") for _, text in heavier.events)
