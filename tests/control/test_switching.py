import numpy as np
import pytest

from groundstation.config import SwitchingConfig
from groundstation.control.switching import SwitchingRule

DT = 0.01


def run(rule, forces, t0=0.0):
    modes = []
    for i, f in enumerate(forces):
        modes.append(rule.update(t0 + i * DT, f))
    return np.array(modes)


def test_enters_only_after_dwell_and_leaves_after_dwell():
    rule = SwitchingRule(SwitchingConfig(threshold_n=0.3, dwell_s=0.3))
    forces = [0.0] * 50 + [1.0] * 100 + [0.0] * 100
    modes = run(rule, forces)
    enter = np.flatnonzero(modes)[0]
    leave = np.flatnonzero(modes)[-1] + 1
    assert (enter - 50) * DT == pytest.approx(0.3, abs=DT + 1e-9)
    assert (leave - 150) * DT == pytest.approx(0.3, abs=DT + 1e-9)


def test_short_spikes_never_switch():
    rule = SwitchingRule(SwitchingConfig(threshold_n=0.3, dwell_s=0.3))
    rng = np.random.default_rng(3)
    # 0.25 s bursts above threshold separated by dips: the dwell timer must restart each time
    forces = np.tile(np.r_[np.full(25, 0.8), np.full(3, 0.1)], 20) + rng.normal(0, 0.01, 560)
    assert not run(rule, forces).any()


def test_brief_dip_during_interaction_keeps_mode():
    rule = SwitchingRule(SwitchingConfig(threshold_n=0.3, dwell_s=0.3))
    forces = [1.0] * 60 + [0.1] * 20 + [1.0] * 60
    modes = run(rule, forces)
    first = np.flatnonzero(modes)[0]
    assert modes[first:].all()


def test_dwell_elapsed_reports_running_timer():
    rule = SwitchingRule(SwitchingConfig(threshold_n=0.3, dwell_s=0.3))
    run(rule, [1.0] * 11)
    assert rule.dwell_elapsed_s(0.10) == pytest.approx(0.10)
    assert not rule.interacting
