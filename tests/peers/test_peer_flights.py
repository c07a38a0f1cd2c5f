"""The foundation's end-to-end flight (tests/e2e/test_demo_flight.py, same assertions) on the real
peers: `--link mavsdk --mocap natnet` (one flight for both), `--mocap qualisys` and `--mocap
vehicle`, i.e. the simulated vehicle's pose through the real natnet and qtm-rt client libraries and
its own telemetry. Two processes, real UDP/TCP on loopback. To save time the scenario is push_x shortened
(procs.push_short_scenario); each report is also written to the test's tmp dir and printed.

And the MAVSDK-only client (tests/peers/mavsdk_offboard_flight.py) flying the simulated vehicle.
"""

import json
import subprocess
import sys

import pytest
from peer_helpers import REPO, free_port
from procs import PUSH_SHORT_DURATION_S, assert_good_push_flight, push_short_scenario


# MAVSDK's link and NatNet's client share one flight: each flight is ~35 s of the suite's 10 minutes
@pytest.mark.parametrize("peer", [["--link", "mavsdk", "--mocap", "natnet"], ["--mocap", "qualisys"],
                                  ["--mocap", "vehicle"]], ids=lambda p: " ".join(p))
def test_demo_flight_on_real_peers(tmp_path, peer):
    scenario = push_short_scenario(tmp_path)
    report = tmp_path / "report.json"
    res = subprocess.run(
        [sys.executable, "-m", "groundstation.cli", "demo", "--headless", "--scenario", str(scenario),
         "--report", str(report), "--mavlink-port", str(free_port()), "--mocap-port", str(free_port()),
         "--duration", str(PUSH_SHORT_DURATION_S), "--set", f"log.dir='{tmp_path}'", *peer],
        capture_output=True, text=True, timeout=120, cwd=REPO)
    print(" ".join(peer), res.stdout[res.stdout.find("take-off"):])
    assert res.returncode == 0, res.stderr[-3000:]
    events = next(tmp_path.glob("demo-*/flight.events.txt")).read_text()
    if "vehicle" in peer:  # the poses share the vehicle link: the IMU is not asked for faster than 100 Hz
        assert "accelerometer fusion: HIGHRES_IMU at 100 Hz" in events
    assert_good_push_flight(json.loads(report.read_text()), events)
    assert "MPC_THR_HOVER from the vehicle" in res.stderr


def test_mavsdk_only_client_flies_the_simulated_vehicle(tmp_path):
    port = free_port()
    sim = subprocess.Popen([sys.executable, "-m", "sim_bridge.cli", "--mavlink", f"udpout:127.0.0.1:{port}",
                            "--mocap", f"127.0.0.1:{free_port()}", "--duration", "60"],
                           stdout=subprocess.PIPE, text=True, cwd=REPO)
    try:
        assert sim.stdout.readline().startswith("sim-vehicle ready")
        res = subprocess.run([sys.executable, str(REPO / "tests" / "peers" / "mavsdk_offboard_flight.py"),
                              f"udpin://127.0.0.1:{port}"], capture_output=True, text=True, timeout=60, cwd=tmp_path)
        assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
        seen = json.loads(res.stdout.strip().splitlines()[-1])
        print(seen)
        assert seen["armed_at_start"] is False and seen["mode_at_start"] == "HOLD" and seen["landed_at_start"] == "ON_GROUND"
        assert seen["mode_offboard"] == "OFFBOARD" and seen["in_air"] is True and seen["climbed_down_m"] < -0.5
        assert seen["mode_landing"] == "LAND" and seen["landed_state_landing"] == "LANDING" and seen["landed"] == "ON_GROUND"
        assert seen["armed_at_end"] is False and abs(seen["final_down_m"]) < 0.05
    finally:
        sim.terminate()
        sim.wait(10)
