"""Each ground-station failsafe against the simulated vehicle over UDP, the fault injected by the
test (a relay that cuts or alters the traffic, crafted datagrams) or by the scenario, never by
patching the ground station. Each ends with the vehicle landed or held and the reason logged."""

import math
import signal
import socket
import struct
import time

import numpy as np

from groundstation import flightlog
from groundstation.link import px4
from procs import read_truth, wait_status

MOCAP = struct.Struct("<4sBBHIId3d4d")  # docs/sim_mocap_protocol.md


def datagram(t_unix: float, position, q=(1.0, 0.0, 0.0, 0.0), name=b"quad1", seq=0) -> bytes:
    return MOCAP.pack(b"GSMC", 1, 1, len(name), seq, 0, t_unix, *position, *q) + name


def in_position(s):
    return s["mode"] == "position"


def landed_and_disarmed(truth) -> bool:
    return -truth["z_m"][-1] < 0.02 and truth["armed"][-1] == 0


def test_bad_poses_are_rejected_and_mocap_loss_lands_through_px4(procs):
    _, mocap = procs.relays()
    procs.sim()
    gs = procs.daemon()
    st = wait_status(gs, in_position, 40)
    here = st["position"]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        target = ("127.0.0.1", procs.mocap_port)
        s.sendto(datagram(time.time(), (math.nan, 0.0, -1.0)), target)  # non-finite: malformed
        s.sendto(datagram(time.time(), (here[0] + 3.0, here[1], here[2])), target)  # 3 m in 10 ms
        s.sendto(datagram(time.time() - 1.0, here), target)  # captured a second ago
    st = wait_status(gs, lambda s: s["poses_rejected"].get("jump") and s["poses_rejected"].get("stale"), 5)
    assert st["mocap"]["bad_packets"] >= 1
    assert st["mode"] == "position" and abs(st["position"][0] - here[0]) < 0.05  # nothing was fused

    mocap.passing = False  # the mocap system goes dark
    st = wait_status(gs, lambda s: s["mode"] == "failsafe", 5)
    assert "no mocap pose" in st["failsafe_reason"]
    assert gs.wait(30) == 0
    time.sleep(1.5)
    t = read_truth(procs.truth)
    assert px4.AUTO_LAND in set(t["custom_mode"].astype(int))
    assert landed_and_disarmed(t)
    events = procs.events()
    assert "failsafe: no mocap pose" in events and "AUTO.LAND accepted" in events


def test_link_loss_stops_commanding_until_the_operator_resumes(procs):
    mav, _ = procs.relays()
    procs.sim()
    gs = procs.daemon()
    wait_status(gs, in_position, 40)
    mav.passing = False
    st = wait_status(gs, lambda s: s["mode"] == "link-lost", 5)
    assert "nothing heard from the vehicle" in st["failsafe_reason"]
    time.sleep(7.0)  # COM_OF_LOSS_T, then the vehicle's own AUTO.LAND from 1 m, then its auto-disarm
    t = read_truth(procs.truth)
    assert px4.AUTO_LAND in set(t["custom_mode"].astype(int))
    assert landed_and_disarmed(t)
    mav.passing = True
    time.sleep(1.5)
    st = wait_status(gs, lambda s: True, 3)
    assert st["mode"] == "link-lost"  # the link is back, but nothing resumes by itself
    gs.send_signal(signal.SIGUSR1)  # the operator's go-ahead
    assert gs.wait(15) == 0
    events = procs.events()
    assert "link lost" in events and "resumed: the vehicle is on the ground" in events


def test_a_collision_is_not_a_push_and_the_geofence_is_a_soft_stop(procs):
    scenario = procs.scenario((12.0, 0.4, (8.0, 0.0, 0.0)), (17.0, 5.0, (1.5, 0.0, 0.0)), ramp_s=0.05)
    procs.sim("--scenario", str(scenario))
    gs = procs.daemon("--set", "safety.geofence_max_ned_m=[1.5, 4.5, 0.0]", "--duration", "29")
    wait_status(gs, in_position, 40)
    assert gs.wait(60) == 0
    time.sleep(1.5)
    t = read_truth(procs.truth)
    events = procs.events()
    assert "treated as a collision, holding" in events
    assert "reference at the geofence" in events
    lift = t["t_mono_s"][np.flatnonzero(-t["z_m"] > 0.05)[0]]  # the scenario's clock starts here
    hit = (t["t_mono_s"] > lift + 11.9) & (t["t_mono_s"] < lift + 16.5)
    # 8 N is more than a 30° tilt can hold, so the vehicle is knocked aside — but the reference is
    # not: no interaction, and the vehicle is back at its hold point before the next push
    assert np.abs(t["x_m"][hit]).max() < 1.0
    assert abs(t["x_m"][np.flatnonzero(hit)[-1]]) < 0.1
    log = flightlog.read(next(procs.tmp.glob("flight-*.csv")))
    lt = np.array(log["t_s"])
    during = (lt > lift + 11.9) & (lt < lift + 16.5)
    assert "interaction" not in set(np.array(log["mode"])[during])
    # the crossing is timed for a tick or two before |f̂| passes max_force_n: the reference yields
    # that long (a centimetre or two; 2.8 cm once under a fresh clone's load), then is put back
    assert np.abs(np.array(log["xr_m"])[during]).max() < 0.05
    assert t["x_m"].max() < 1.5 + 0.1  # stopped at the wall (within the position loop's tracking error)
    assert t["x_m"].max() > 1.3  # and did go there
    # the reference is a soft stop, not a jump: it slows down before the wall and never steps
    xr, vxr = np.array(log["xr_m"]), np.array(log["vxr_m_s"])
    assert xr.max() <= 1.5 + 1e-9
    assert np.abs(vxr[xr > 1.48]).max() < 0.15
    flying = np.isin(np.array(log["mode"]), ("position", "interaction"))
    assert np.abs(np.diff(xr[flying])).max() < 0.05
    assert landed_and_disarmed(t)


def test_a_diverging_estimator_holds_then_lands(procs):
    _, mocap = procs.relays()
    procs.sim()
    gs = procs.daemon()
    wait_status(gs, in_position, 40)
    flip = [1.0]

    def jitter(data: bytes):  # ±4 cm per frame: under the jump gate, far outside the noise model
        fields = list(MOCAP.unpack_from(data))
        flip[0] = -flip[0]
        fields[7] += 0.04 * flip[0]
        return MOCAP.pack(*fields) + data[MOCAP.size:]

    mocap.alter = jitter
    st = wait_status(gs, lambda s: s["mode"] == "failsafe", 10)
    assert "estimator unhealthy" in st["failsafe_reason"]
    assert gs.wait(30) == 0
    time.sleep(1.5)
    assert landed_and_disarmed(read_truth(procs.truth))
    events = procs.events()
    assert "estimator unhealthy" in events and "holding" in events


def test_second_sigint_kills(procs):
    procs.sim()
    gs = procs.daemon()
    wait_status(gs, in_position, 40)
    gs.send_signal(signal.SIGINT)  # land ...
    time.sleep(0.3)
    gs.send_signal(signal.SIGINT)  # ... no: kill
    assert gs.wait(20) == 0
    time.sleep(1.5)
    t = read_truth(procs.truth)
    disarm = np.flatnonzero(np.diff(t["armed"]) < 0)[0] + 1
    assert -t["z_m"][disarm] > 0.5  # disarmed in the air: the motors stopped
    assert -t["z_m"][-1] < 0.01
    assert "KILL" in procs.events()
