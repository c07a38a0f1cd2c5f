"""PX4's own failsafes with PX4 flying our physics (sim_bridge.hil, the iris on airframe 10016, PX4's
defaults) and the ground station flying it on the simulated mocap stream, which it forwards to PX4
as ODOMETRY: the only position PX4 has, as in a mocap lab. Each fault is made by the test: the
ground station dies (offboard loss), the mocap stream stops (the ground station asks PX4 to land),
a kill (forced disarm), the vehicle link cut both ways. PX4's mode, arming, motors and the
vehicle's height come from our truth log (PX4's mode from its CURRENT_MODE at 50 Hz), the ground
station's side from its event log. Once the ground station stops forwarding the mocap pose,
PX4's EKF2 dead-reckons on its IMU for EKF2_NOAID_TOUT (5 s), longer than a landing from 1 m.
"""

import signal
import time

import numpy as np

from px4procs import STALL_TOLERANT, STALL_TOLERANT_S
from groundstation.link import px4 as px4_modes

OF_LOSS_T_S = 1.0  # PX4's COM_OF_LOSS_T default; COM_OBL_RC_ACT 4 (land) is the launcher's (px4_sitl.FAILSAFE_PARAMS)
MODE_SEEN_S = 0.1  # PX4's mode reaches the truth log within a CURRENT_MODE period (20 ms) and a truth row
TOUCHDOWN_S = 2.5  # AUTO.LAND from 1 m at MPC_LAND_SPEED 0.7 m/s
LANDED_S = 8.0  # ... then PX4's land detector and COM_DISARM_LAND 2 s


def in_position(s: dict) -> bool:
    return s["mode"] == "position"


def first_time(t: dict, mask: np.ndarray, after_s: float) -> float | None:
    rows = np.flatnonzero(mask & (t["t_mono_s"] > after_s))
    return float(t["t_mono_s"][rows[0]]) if rows.size else None


def fly_to_hold(px4procs, relay: bool = False, mocap_relay: bool = False):
    """In position hold at 1 m, the ground station tolerant of this machine's stalls (STALL_TOLERANT)."""
    px4procs.vehicle(airframe="iris", mocap_relay=mocap_relay)
    gs = px4procs.daemon("--duration", "120", *STALL_TOLERANT, relay=relay)
    gs.wait_status(in_position, 60)
    time.sleep(2.0)
    return gs


def assert_landed_and_disarmed(t: dict, landing_s: float) -> None:
    """AUTO.LAND from `landing_s` went straight down: on the floor within TOUCHDOWN_S, at PX4's land
    speed, never climbing back; then PX4's land detector and its auto-disarm, the motors off."""
    height = -t["z_m"]
    after = t["t_mono_s"] >= landing_s
    assert height[after].max() < height[after][0] + 0.05
    down = np.flatnonzero(after & (height < 0.005))
    assert down.size and t["t_mono_s"][down[0]] - landing_s < TOUCHDOWN_S
    assert t["vz_m_s"][down[0] - 1] < 0.9  # MPC_LAND_SPEED 0.7 m/s
    assert height[-1] == 0.0 and t["armed"][-1] == 0 and t["landed_state"][-1] == 1
    assert np.all(np.column_stack([t[f"esc{i}"] for i in range(4)])[-10:] == 0.0)


def test_offboard_loss_px4_lands_after_com_of_loss_t(px4procs):
    gs = fly_to_hold(px4procs)
    lost_s = time.monotonic()
    gs.proc.kill()  # SIGKILL: the setpoint stream stops (and with it the ODOMETRY)
    gs.wait(5)
    t = px4procs.read_truth(settle_s=LANDED_S)
    modes = t["custom_mode"].astype(int)
    landing_s = first_time(t, modes == px4_modes.AUTO_LAND, lost_s)
    assert landing_s is not None, f"PX4 never switched to AUTO.LAND: {set(modes)}"
    # the last setpoint left within a control tick before the kill
    assert OF_LOSS_T_S - 0.05 <= landing_s - lost_s <= OF_LOSS_T_S + MODE_SEEN_S + 0.2
    until = t["t_mono_s"] < landing_s
    flying = (t["t_mono_s"] > lost_s) & until
    assert np.all(modes[flying] == px4_modes.OFFBOARD)  # PX4 flew the last setpoint until then
    assert -t["z_m"][flying].min() > 0.8  # which held it up
    assert_landed_and_disarmed(t, landing_s)


def test_mocap_loss_the_ground_station_asks_px4_to_land(px4procs):
    gs = fly_to_hold(px4procs, mocap_relay=True)
    cut_s = time.monotonic()
    px4procs.mocap_relay.passing = False  # the mocap stream stops; the vehicle link stays up
    st = gs.wait_status(lambda s: s["mode"] in ("failsafe", "landing", "landed"), 5)
    assert "no mocap pose" in (st.get("failsafe_reason") or "")
    assert gs.wait(LANDED_S + 10) == 0  # landed by PX4, the ground station is done
    t = px4procs.read_truth(settle_s=1.0)
    modes = t["custom_mode"].astype(int)
    landing_s = first_time(t, modes == px4_modes.AUTO_LAND, cut_s)
    assert landing_s is not None, f"PX4 never switched to AUTO.LAND: {set(modes)}"
    # [safety] mocap_coast_s, then MAV_CMD_DO_SET_MODE AUTO.LAND and PX4's answer
    assert landing_s - cut_s < STALL_TOLERANT_S + 0.3 + MODE_SEEN_S
    assert -t["z_m"][t["t_mono_s"] <= landing_s][-1] > 0.8  # asked while still holding at 1 m
    assert_landed_and_disarmed(t, landing_s)
    events = px4procs.events()
    assert "failsafe: no mocap pose" in events and "AUTO.LAND accepted by the vehicle" in events


def test_kill_is_a_forced_disarm_that_stops_the_motors_in_the_air(px4procs):
    gs = fly_to_hold(px4procs)
    kill_s = time.monotonic()
    gs.signal(signal.SIGUSR2)  # the daemon's kill: COMPONENT_ARM_DISARM 0 with PX4's magic 21196
    assert gs.wait(20) == 0  # the vehicle is down: nothing left to land
    assert gs.last["mode"] == "landed" and gs.last["armed"] is False
    t = px4procs.read_truth(settle_s=1.5)  # the fall from 1 m takes ~0.45 s
    disarmed_s = first_time(t, t["armed"] == 0, kill_s)
    assert disarmed_s is not None and disarmed_s - kill_s < 0.5
    after = t["t_mono_s"] >= disarmed_s
    escs = np.column_stack([t[f"esc{i}"] for i in range(4)])
    rotors = np.column_stack([t[f"rotor{i}_rad_s"] for i in range(4)])
    assert np.all(escs[after] == 0.0)  # PX4's outputs: 0 from the disarm on
    assert rotors[after][0].min() > 500.0  # the rotors still at hover speed at that instant ...
    assert rotors[t["t_mono_s"] > disarmed_s + 0.3].max() < 1.0  # ... stopped 0.3 s later (25 ms spin-down)
    height = -t["z_m"]
    assert height[after][0] > 0.8  # the motors stopped in the air
    assert height[-1] < 0.02 and t["armed"][-1] == 0
    events = px4procs.events()
    assert "KILL: forced disarm" in events and "kill acknowledged" in events


def test_link_loss_the_ground_station_stops_and_px4_lands_on_offboard_loss(px4procs):
    gs = fly_to_hold(px4procs, relay=True)
    cut_s = time.monotonic()
    px4procs.relay.passing = False  # nothing passes either way: no setpoints, no ODOMETRY, no telemetry
    st = gs.wait_status(lambda s: s["mode"] == "link-lost", 5)
    assert "nothing heard from the vehicle" in st["failsafe_reason"]
    t = px4procs.read_truth(settle_s=LANDED_S)
    modes = t["custom_mode"].astype(int)
    landing_s = first_time(t, modes == px4_modes.AUTO_LAND, cut_s)
    assert landing_s is not None, f"PX4 never switched to AUTO.LAND: {set(modes)}"
    assert OF_LOSS_T_S - 0.05 <= landing_s - cut_s <= OF_LOSS_T_S + MODE_SEEN_S + 0.2
    assert_landed_and_disarmed(t, landing_s)
    px4procs.relay.passing = True
    time.sleep(2.0)
    assert gs.statuses[-1]["mode"] == "link-lost"  # the link is back, but nothing resumes by itself
    gs.signal(signal.SIGUSR1)  # the operator's go-ahead
    assert gs.wait(15) == 0
    assert gs.last["mode"] == "landed" and gs.last["armed"] is False
    events = px4procs.events()
    assert "link lost" in events and "resumed: the vehicle is on the ground" in events
