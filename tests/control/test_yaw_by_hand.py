"""Yaw admittance: a twist about the vertical turns the vehicle and it holds the new heading; off,
the heading is held (lockstep against the simulator's physics and PX4-shaped rate loop)."""

import math


from demo_helpers import scenario_config
from lockstep import Lockstep
from sim_bridge.params import load_config
from sim_bridge.scenario import Push, Scenario

TWIST = Scenario("twist", pushes=(Push(12.0, 3.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.03), 0.3),))


def heading_deg(ls) -> float:
    r = ls.quad.r_frd_to_ned
    return math.degrees(math.atan2(r[1, 0], r[0, 0]))


def fly(yaw_admittance: bool):
    cfg = scenario_config("push_x").replace("yaw", admittance=yaw_admittance)
    ls = Lockstep(cfg, load_config(), TWIST)
    ls.take_off_and_settle()
    t0 = ls.clock.origin_s
    ls.run_until(t0 + 11.9)
    start = heading_deg(ls)
    ls.run_until(t0 + 19.0)
    settled = heading_deg(ls)
    ls.run_until(t0 + 23.0)
    return ls, start, settled, heading_deg(ls)


def test_a_twist_turns_it_and_it_holds_the_new_heading():
    ls, start, settled, later = fly(True)
    texts = [text for _, text in ls.loop.events]
    assert any(t.startswith("yaw interaction") for t in texts) and any(t.startswith("yaw held at") for t in texts)
    assert abs(settled - start) > 30.0  # it turned with the hand
    assert abs(later - settled) < 2.0  # and stays where it was left


def test_without_yaw_admittance_it_keeps_its_heading():
    ls, start, settled, later = fly(False)
    assert not any(text.startswith("yaw") for _, text in ls.loop.events)
    assert abs(settled - start) < 3.0 and abs(later - start) < 3.0
