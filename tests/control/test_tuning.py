"""Live tuning judged by the near-hover analysis before it is applied."""

import numpy as np

from groundstation import config, tuning
from groundstation.control.noise_floor import measure

CFG = config.load()


def test_the_shipped_tuning_may_fly():
    assert tuning.verdict(CFG) is None


def test_a_slow_attitude_loop_under_a_fast_position_loop_is_refused_with_block_and_eigenvalue():
    new, why = tuning.live_change(CFG, "controller", {"attitude_time_constant_s": 1.0, "position_time_constant_s": 0.3})
    assert new is None
    assert why.startswith("refused: axis x, controller block: unstable, eigenvalue +")


def test_no_damping_and_no_stiffness_is_refused_as_a_double_integrator():
    new, why = tuning.live_change(CFG, "admittance", {"damping_ns_per_m": [0.0, 0.0, 0.0]})
    assert new is None and "admittance block: unstable" in why


def test_a_very_light_damping_is_marginal():
    new, why = tuning.live_change(CFG, "admittance", {"damping_ns_per_m": [0.02, 0.02, 0.02]})
    assert new is None and "admittance block: marginal" in why and "decays in 25 s" in why


def test_a_stable_change_is_applied_and_a_bad_key_named():
    new, why = tuning.live_change(CFG, "admittance", {"mass_kg": [1.0, 1.0, 1.0]})
    assert why == "" and new.admittance.mass_kg == (1.0, 1.0, 1.0)
    new, why = tuning.live_change(CFG, "admittance", {"mass_kg": [-1.0, 1.0, 1.0]})
    assert new is None and "[admittance] mass_kg" in why
    new, why = tuning.live_change(CFG, "estimator", {"position_noise_m": 0.001})
    assert new is None and "not a live setting" in why


def test_threshold_and_dwell_are_judged_against_the_noise_floor():
    rng = np.random.default_rng(0)
    t = np.arange(0, 2.0, 0.01)
    floor = measure(t, rng.normal(0, 0.06, (len(t), 3)), 0.3)
    assert tuning.live_change(CFG, "switching", {"threshold_n": 0.3}, floor)[1] == ""
    new, why = tuning.live_change(CFG, "switching", {"threshold_n": 0.1}, floor)
    assert new is None and "not safely above" in why
    # a shorter dwell lets the rule switch on shorter noise peaks: the same threshold may no longer do
    shorter = floor.for_dwell(0.02)
    assert shorter.dwell_floor_n > floor.dwell_floor_n


def test_the_loop_applies_a_stable_retune_between_ticks_and_refuses_an_unstable_one():
    from groundstation.loop import ControlLoop

    loop = ControlLoop(CFG)
    ok, why = loop.retune(1.0, "admittance", {"mass_kg": [0.8, 0.8, 0.8], "damping_ns_per_m": [0.6, 0.6, 0.6]})
    assert ok and loop.admittance.cfg.mass_kg == (0.8, 0.8, 0.8) and loop.cfg.admittance.damping_ns_per_m == (0.6,) * 3
    ok, why = loop.retune(2.0, "controller", {"attitude_time_constant_s": 1.0, "position_time_constant_s": 0.3})
    assert not ok and "controller block: unstable" in why
    assert loop.cfg.controller.attitude_time_constant_s == CFG.controller.attitude_time_constant_s  # untouched
    assert any("refused" in text for _, text in loop.events) and any("applied" in text for _, text in loop.events)
