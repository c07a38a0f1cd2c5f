"""PX4's own failsafes with the ground station flying PX4 SIH (`--mocap vehicle`), each fault made
by the test: the setpoint stream stops (the ground station dies), a kill (forced disarm), the link
cut both ways (a relay). PX4's mode, arming and the vehicle's height come from SIH's ground truth.

Mocap loss does not apply here: with `--mocap vehicle` the pose comes over the vehicle link, so a
pose stream cannot be lost without the link (that is the link-loss test); the ground station's
AUTO.LAND on mocap loss is test_hil_failsafes.py's, with the HIL simulator's separate mocap stream.

SIH runs at CLOCK_MATCHED_SPEED and switching is out of reach (test_daemon_flight.py says why):
the subject is what PX4 and the ground station do when something fails, not the hold itself. For
the same reason the ground station coasts 0.3 s on a pose gap instead of 0.1 s: on this busy 2-core
machine it was itself not scheduled for 105–150 ms now and then, and its mocap-loss failsafe then
ended the flight before the fault under test (docs/px4.md).
Until COM_OF_LOSS_T expires PX4 keeps flying the last SET_ATTITUDE_TARGET (body rates and thrust);
the ground station's hover commands on SIH swing by ±1.5 rad/s (docs/px4.md), so PX4's default
1 s of the last one tilted SIH by 25° to past 90° (it flipped and fell). These tests take
COM_OF_LOSS_T = 0.3 s, which docs/px4.md recommends for rate setpoints.
"""

import signal
import time

import numpy as np
import pytest

from px4procs import CLOCK_MATCHED_SPEED
from groundstation.link import px4 as px4_modes

NO_SWITCHING = ("--set", "switching.threshold_n=5", "--set", "safety.max_force_n=20")
COAST = ("--set", "safety.mocap_coast_s=0.3")
OF_LOSS_T_S = 0.3  # COM_OF_LOSS_T (PX4's default 1 s: see above)
OF_LOSS = f"COM_OF_LOSS_T={OF_LOSS_T_S}"
HEARTBEAT_S = 1.0  # custom_mode in the truth log comes from the display link's 1 Hz HEARTBEAT


def in_position(s: dict) -> bool:
    return s["mode"] == "position"


def first_time(t: dict, mask: np.ndarray, after_s: float) -> float | None:
    rows = np.flatnonzero(mask & (t["t_mono_s"] > after_s))
    return float(t["t_mono_s"][rows[0]]) if rows.size else None


def fly_to_hold(px4procs, *params: str, relay: bool = False):
    px4procs.vehicle(OF_LOSS, *params, speed=CLOCK_MATCHED_SPEED)
    gs = px4procs.daemon("--duration", "120", *NO_SWITCHING, *COAST, relay=relay)
    gs.wait_status(in_position, 60)
    time.sleep(2.0)
    return gs


@pytest.mark.parametrize("action, mode, lands", [(4, px4_modes.AUTO_LAND, True), (5, px4_modes.AUTO_LOITER, False)],
                         ids=["land", "hold"])
def test_offboard_loss_px4_lands_or_holds_as_configured(px4procs, action, mode, lands):
    gs = fly_to_hold(px4procs, f"COM_OBL_RC_ACT={action}")
    lost_s = time.monotonic()
    gs.proc.kill()  # SIGKILL: the setpoint stream just stops
    gs.wait(5)
    # COM_OF_LOSS_T, then AUTO.LAND from 1 m at MPC_LAND_SPEED 0.7 m/s and COM_DISARM_LAND 2 s
    t = px4procs.read_truth(settle_s=12.0 if lands else 15.0)  # AUTO.LOITER climbs back for up to ~7 s
    modes = t["custom_mode"].astype(int)
    switched_s = first_time(t, modes == mode, lost_s)
    assert switched_s is not None, f"PX4 never switched to {px4_modes.mode_name(mode)}: {set(modes)}"
    # the last setpoint left just before the kill; the mode is seen with the next 1 Hz heartbeat
    assert OF_LOSS_T_S - 0.05 <= switched_s - lost_s <= OF_LOSS_T_S + HEARTBEAT_S + 0.5
    after = t["t_mono_s"] > switched_s
    height = -t["z_m"]
    if lands:
        assert height[-1] < 0.05 and t["armed"][-1] == 0
    else:  # AUTO.LOITER, still armed, and back holding its height (PX4's own estimate and controller);
        # the last setpoint's tilt costs height first: 0.4 m, 0.6 m, and once down to the ground and up again
        assert t["armed"][-1] == 1 and set(modes[after]) == {mode}
        # holding, not landing (AUTO.LAND sinks at 0.7 m/s): PX4's altitude hold on SIH wobbles ±6 cm
        last_2s = t["t_mono_s"] > t["t_mono_s"][-1] - 2.0
        assert height[-1] > 0.5 and np.ptp(height[last_2s]) < 0.25 and np.all(np.abs(t["vz_m_s"][last_2s]) < 0.3)


def test_kill_is_a_forced_disarm_in_the_air(px4procs):
    gs = fly_to_hold(px4procs)
    kill_s = time.monotonic()
    gs.signal(signal.SIGUSR2)  # the daemon's kill: COMPONENT_ARM_DISARM 0 with PX4's magic 21196
    assert gs.wait(20) == 0  # the vehicle is down: nothing left to land
    assert gs.last["mode"] == "landed" and gs.last["armed"] is False
    t = px4procs.read_truth(settle_s=1.5)  # the fall from 1 m takes ~0.5 s
    disarmed_s = first_time(t, t["armed"] == 0, kill_s)
    assert disarmed_s is not None and disarmed_s - kill_s < 0.5
    height = -t["z_m"]
    assert height[t["t_mono_s"] >= disarmed_s][0] > 0.7  # the motors stopped in the air
    assert height[-1] < 0.05
    assert float(np.max(t["thrust_norm_cmd"][t["t_mono_s"] > disarmed_s + 0.1])) == 0.0  # and stayed stopped
    events = px4procs.events()
    assert "KILL: forced disarm" in events and "kill acknowledged" in events


def test_link_loss_the_ground_station_stops_and_px4_lands_on_offboard_loss(px4procs):
    gs = fly_to_hold(px4procs, relay=True)
    cut_s = time.monotonic()
    px4procs.relay.passing = False  # nothing passes either way
    st = gs.wait_status(lambda s: s["mode"] == "link-lost", 5)
    assert "nothing heard from the vehicle" in st["failsafe_reason"]
    t = px4procs.read_truth(settle_s=12.0)  # COM_OF_LOSS_T, then AUTO.LAND from 1 m and PX4's auto-disarm
    modes = t["custom_mode"].astype(int)
    landing_s = first_time(t, modes == px4_modes.AUTO_LAND, cut_s)
    assert landing_s is not None and OF_LOSS_T_S - 0.05 <= landing_s - cut_s <= OF_LOSS_T_S + HEARTBEAT_S + 0.5
    assert -t["z_m"][-1] < 0.05 and t["armed"][-1] == 0
    px4procs.relay.passing = True
    time.sleep(2.0)
    assert gs.statuses[-1]["mode"] == "link-lost"  # the link is back, but nothing resumes by itself
    gs.signal(signal.SIGUSR1)  # the operator's go-ahead
    assert gs.wait(15) == 0
    assert gs.last["mode"] == "landed" and gs.last["armed"] is False
    events = px4procs.events()
    assert "link lost" in events and "resumed: the vehicle is on the ground" in events
