"""PX4 SITL flying the built-in simulator's physics (sim_bridge.hil): airframe 10016 none_iris on the
`iris` profile, PX4's default gains and CA_ROTOR_KM 0.05, a mocap lab's EKF2 (vision only, the
ground station forwarding the simulated mocap stream as ODOMETRY). The launcher, a daemon flight
and the demo; PX4's failsafes are test_hil_failsafes.py."""

import json
import re
import subprocess
import sys

import numpy as np

from px4procs import REPO, STALL_TOLERANT, pgrep_px4
from procs import read_truth
from groundstation.link import px4 as px4_modes

FLIGHT_S = 30.0


def test_sim_vehicle_px4_airframe_runs_px4_in_lockstep_with_our_physics_and_stops_it_cleanly(px4procs):
    ready = px4procs.vehicle(airframe="iris")
    assert ready["px4-airframe"] == "none_iris" and ready["airframe"] == "iris" and ready["scenario"] == "none"
    n = int(ready["instance"])
    assert ready["simulator"] == f"tcp://127.0.0.1:{4560 + n}" and ready["mavlink"] == f"udpout:127.0.0.1:{14540 + n}"
    log = px4procs.px4_log()
    assert f"Simulator connected on TCP port {4560 + n}" in log
    assert "setting initial absolute time to 4000 us" in log  # PX4's clock: our first HIL_SENSOR's time_usec
    for name, value in (("EKF2_EV_CTRL", 15), ("EKF2_HGT_REF", 3), ("EKF2_GPS_CTRL", 0), ("SYS_HAS_GPS", 0)):
        assert re.search(rf"{name}: curr: \S+ -> new: {value}\b", log), name  # a mocap lab's EKF2
    t = px4procs.read_truth(settle_s=5.0)
    assert px4procs.stop_vehicle() == 0
    assert pgrep_px4(px4procs.workdir) == []
    assert "PX4 Exiting" in px4procs.px4_log()  # its own clean exit, the clock stepping on meanwhile
    # PX4 answered nearly every step in lockstep once it had outputs; a step not waited for is one where
    # PX4 or the simulator lost the CPU for more than [hil] lockstep_timeout_s (a loaded machine)
    summary = re.search(r"hil: (\d+) HIL_SENSOR, (\d+) replies in lockstep .* (\d+) timeouts", px4procs.sim_stderr)
    assert summary is not None, px4procs.sim_stderr
    sent, replies, timeouts = (int(v) for v in summary.groups())
    assert sent > 5 * 250 and replies > 0.97 * sent and timeouts < 0.01 * sent, px4procs.sim_stderr
    # the truth log: our physics every 10 ms, on the clock PX4 was stepped on, PX4's mode and state in it
    assert np.allclose(np.diff(t["t_sim_s"]), 0.01, atol=1e-6)
    assert np.ptp(t["t_mono_s"] - t["t_sim_s"]) < 1e-5  # t_mono = mono0 + t_sim
    assert t["custom_mode"][-1] == px4_modes.AUTO_LOITER and t["landed_state"][-1] == 1  # booted, on the ground
    assert np.all(t["armed"] == 0) and np.all(t["z_m"] == 0.0)


def test_the_daemon_flies_the_iris_on_px4_through_takeoff_hold_and_landing(px4procs):
    px4procs.vehicle(airframe="iris")
    gs = px4procs.daemon("--duration", str(FLIGHT_S), *STALL_TOLERANT)
    gs.wait_status(lambda s: s["mode"] == "position", 60)
    assert gs.wait(FLIGHT_S + 60) == 0, "".join(gs.stderr)
    assert gs.last["mode"] == "landed" and gs.last["armed"] is False
    modes = [s["mode"] for s in gs.statuses]
    assert "failsafe" not in modes and "interaction" not in modes, "".join(gs.stderr)
    t = px4procs.read_truth(settle_s=1.0)
    height = -t["z_m"]
    offboard = t["custom_mode"].astype(int) == px4_modes.OFFBOARD
    assert (offboard & (height > 0.5)).sum() > 20 * 100  # ≥ 20 s of OFFBOARD flight, truth rows at 100 Hz
    at_1m = np.flatnonzero(height > 0.98)
    hold = (t["t_mono_s"] > t["t_mono_s"][at_1m[0]] + 3.0) & (t["t_mono_s"] < t["t_mono_s"][at_1m[-1]])
    assert np.abs(height[hold] - 1.0).max() < 0.05  # the 1 m hold, from 3 s after reaching it to the landing
    assert height[-1] < 0.02 and t["armed"][-1] == 0
    assert t["landed_state"][-1] == 1  # PX4's land detector: on the ground
    events = px4procs.events()
    assert "mass 1.500 kg" in events  # the user weighed the iris
    for text in ("OFFBOARD accepted", "armed", "calibrated: hover thrust", "position hold", "touchdown", "disarmed"):
        assert text in events


def test_demo_px4_airframe_flies_the_scenario_on_px4_and_reports_against_our_truth(tmp_path):
    report = tmp_path / "report.json"
    r = subprocess.run([sys.executable, "-m", "groundstation.cli", "demo", "--px4", "--airframe", "iris", "--headless",
                        "--scenario", "push_x", "--duration", "20", "--report", str(report),
                        "--set", f"log.dir='{tmp_path}'", *STALL_TOLERANT],
                       capture_output=True, text=True, cwd=REPO, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "px4-airframe=none_iris" in r.stderr and " airframe=iris mass_kg=1.5 " in r.stderr and " scenario=push_x " in r.stderr
    assert "the simulated vehicle weighs 1.5 kg" in r.stderr and "mass_kg=1.5 " in r.stderr
    (out,) = tmp_path.glob("demo-*")
    assert pgrep_px4(out / "px4") == []
    t = read_truth(out / "truth.csv")
    assert px4_modes.OFFBOARD in set(t["custom_mode"].astype(int))
    assert t["fx_n"].max() == 1.0  # push_x's 1 N along +x acted on the physics PX4 flew
    result = json.loads(report.read_text())
    assert result["scenario"].endswith("push_x.toml") and len(result["pushes_s"]) == 1
    assert abs(result["max_height_m"] - float(np.max(-t["z_m"]))) < 1e-3  # measured on our truth
    assert result["landed_ok"]  # on the ground, disarmed, ground station landed
