"""The README's main job, in real time: `groundstation demo` with the simulated vehicle in its own
process, MAVLink 2 and mocap over UDP, a 1 N push, measured against the simulator's truth."""

import json
import subprocess
import sys

import pytest

from procs import REPO, free_udp_port


def test_demo_push_over_udp_between_processes(tmp_path):
    report = tmp_path / "report.json"
    res = subprocess.run(
        [sys.executable, "-m", "groundstation.cli", "demo", "--headless", "--scenario", "push_x",
         "--report", str(report), "--mavlink-port", str(free_udp_port()), "--mocap-port", str(free_udp_port()),
         "--set", f"log.dir='{tmp_path}'"],
        capture_output=True, text=True, timeout=120, cwd=REPO)
    assert res.returncode == 0, res.stderr[-3000:]
    r = json.loads(report.read_text())
    assert r["takeoff_ok"] and r["landed_ok"]
    assert r["max_height_m"] == pytest.approx(1.0, abs=0.08)
    assert r["false_switches"] == 0
    assert len(r["interaction_intervals"]) == 1
    assert r["detect_delay_s"][0] <= 0.3 + 0.2
    assert r["force_rms_error_n"] < 0.1
    assert r["apparent_mass_kg"] == pytest.approx(0.5, rel=0.2)
    assert r["apparent_damping_ns_per_m"] == pytest.approx(0.5, rel=0.2)
    assert r["hold_drift"] and r["hold_drift"][0]["drift_m"] < 0.05
    events = next(tmp_path.glob("demo-*/flight.events.txt")).read_text()
    for text in ("OFFBOARD accepted", "armed", "interaction", "touchdown", "disarmed"):
        assert text in events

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
