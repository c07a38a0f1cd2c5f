"""The paper's eq. (3) in its general form: a desired trajectory (a figure eight) pushed off, with
and without stiffness (lockstep against the simulator's physics, scenario figure8)."""

import numpy as np
import pytest

from demo_helpers import scenario_config
from lockstep import Lockstep
from sim_bridge.params import load_config
from sim_bridge.scenario import Scenario


def fly(stiffness_n_per_m: float):
    cfg = scenario_config("figure8").replace("admittance", stiffness_n_per_m=[stiffness_n_per_m] * 3)
    ls = Lockstep(cfg, load_config(), Scenario.load("figure8"))
    ls.take_off_and_settle()
    ls.run_until(ls.clock.origin_s + ls.scenario.end_s)
    return ls, ls.report()


@pytest.fixture(scope="module")
def springy():
    return fly(1.0)


@pytest.fixture(scope="module")
def loose():
    return fly(0.0)


def test_it_flies_the_eight(springy, loose):
    for _, r in (springy, loose):
        assert r["trajectory_rms_m"] is not None and r["trajectory_rms_m"] <= 0.05
        assert r["false_switches"] == 0 and len(r["interaction_intervals"]) == 2


def test_with_stiffness_it_returns_and_the_hand_feels_the_spring(springy):
    _, r = springy
    assert r["apparent_stiffness_n_per_m"] == pytest.approx(1.0, rel=0.2)
    for ret in r["returns"]:
        assert 0.5 < ret["max_offset_m"] < 1.5  # 1 N on 1 N/m (less what the damping took)
        assert ret["return_s"] is not None and ret["return_s"] < 8.0


def test_without_stiffness_it_stays_where_it_was_left_and_the_eight_goes_on_from_there(loose):
    ls, r = loose
    a = ls.trace.arrays()
    t = a["t_s"] - ls.clock.origin_s
    des = a["des"]
    for (ps, pe), axis in zip(r["pushes_s"], (1, 0)):  # east, then north
        before = des[np.searchsorted(t, ps - 1.0)]
        after = des[np.searchsorted(t, pe + 6.0)]
        shift = after - before  # the eight's own motion over the same time is at most its size
        assert abs(shift[axis]) > 1.0
    # and the vehicle is on the shifted eight afterwards, as before
    assert r["trajectory_rms_m"] <= 0.05
