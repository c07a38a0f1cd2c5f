"""The README's main job, in real time: `groundstation demo` with the simulated vehicle in its own
process, MAVLink 2 and mocap over UDP, a 1 N push (push_x shortened: the push's length is not what
this checks), measured against the simulator's truth."""

import json
import subprocess
import sys


from procs import PUSH_SHORT_DURATION_S, REPO, assert_good_push_flight, free_udp_port, push_short_scenario


def test_demo_push_over_udp_between_processes(tmp_path):
    report = tmp_path / "report.json"
    res = subprocess.run(
        [sys.executable, "-m", "groundstation.cli", "demo", "--headless",
         "--scenario", str(push_short_scenario(tmp_path)), "--duration", str(PUSH_SHORT_DURATION_S),
         "--report", str(report), "--mavlink-port", str(free_udp_port()), "--mocap-port", str(free_udp_port()),
         "--set", f"log.dir='{tmp_path}'"],
        capture_output=True, text=True, timeout=120, cwd=REPO)
    assert res.returncode == 0, res.stderr[-3000:]
    events = next(tmp_path.glob("demo-*/flight.events.txt")).read_text()
    assert_good_push_flight(json.loads(report.read_text()), events)

    # the Fig. 4 style figure of that flight, from its saved log
    log = next(tmp_path.glob("demo-*/flight.csv"))
    png = tmp_path / "flight.png"
    res = subprocess.run([sys.executable, "-m", "groundstation.cli", "plot", str(log), "--out", str(png)],
                         capture_output=True, text=True, timeout=60, cwd=REPO)
    assert res.returncode == 0, res.stderr
    import matplotlib.image

    image = matplotlib.image.imread(png)
    assert image.shape[0] > 600 and image.shape[1] > 800
    assert image[..., :3].std() > 0.05  # drawn, not blank

    # the vehicle's attitude and position streams, not flown on, came down to [link] telemetry_hz
    # (HIGHRES_IMU stays: the accelerometer is fused by default)
    assert "telemetry ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED at 10 Hz" in events
    from pymavlink import mavutil

    tlog = mavutil.mavlink_connection(str(next(tmp_path.glob("demo-*/flight.tlog"))), dialect="common")
    stamps = []
    while (msg := tlog.recv_match(type="ATTITUDE")) is not None:
        stamps.append(msg._timestamp)
    late = [t for t in stamps if t > stamps[-1] - 10.0]  # the last 10 s, long after the request
    assert 9.0 <= len(late) / 10.0 <= 11.0
