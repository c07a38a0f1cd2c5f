"""The ground-station daemon flies PX4 SIH on its own estimate (`--mocap vehicle`): take-off,
hover, landing, disarm, exit 0, and its last --json line says so.

Two clocks: PX4's own (SIH as PX4 runs it, ~2 % slower than the host's here: its poses then age
~20 ms/s in the ground station, issue 11, docs/px4.md) and SIH run at CLOCK_MATCHED_SPEED. The
switching threshold is raised out of reach: on SIH f̂ carries biases the ground station does not
model yet (docs/px4.md), and a false switch makes the hold wander, which is not this test's subject.
"""

import numpy as np
import pytest

from px4procs import CLOCK_MATCHED_SPEED
from groundstation.link import px4 as px4_modes

NO_SWITCHING = ("--set", "switching.threshold_n=5", "--set", "safety.max_force_n=20")
FLIGHT_S = 30.0


@pytest.mark.parametrize("speed", [None, CLOCK_MATCHED_SPEED], ids=["px4-clock", "clock-matched"])
def test_the_daemon_takes_off_hovers_lands_and_disarms_on_sih(px4procs, speed):
    px4procs.vehicle(speed=speed)
    gs = px4procs.daemon("--duration", str(FLIGHT_S), *NO_SWITCHING)
    gs.wait_status(lambda s: s["mode"] == "position", 60)
    assert gs.wait(FLIGHT_S + 60) == 0, "".join(gs.stderr)
    last = gs.last
    assert last["mode"] == "landed" and last["armed"] is False  # the last line: after the disarm
    modes = [s["mode"] for s in gs.statuses]
    assert "failsafe" not in modes, "".join(gs.stderr)
    assert modes.count("position") >= FLIGHT_S - 15  # held for most of the flight (status lines at 1 Hz)
    t = px4procs.read_truth(settle_s=1.0)
    height = -t["z_m"]
    assert 0.85 < height.max() < 1.3  # take-off to [mission] takeoff_height_m = 1 m
    assert height[-1] < 0.05 and t["armed"][-1] == 0
    hold = np.isin(t["custom_mode"].astype(int), [px4_modes.OFFBOARD]) & (height > 0.5)
    assert hold.sum() > 20 * 50  # ≥ 20 s of OFFBOARD flight at 50 Hz truth rows
    events = px4procs.events()
    for text in ("OFFBOARD accepted", "armed", "position hold", "touchdown", "disarmed"):
        assert text in events
