"""`groundstation demo --px4`: PX4 SIH started and stopped by the demo, its ground truth recorded and
the report measured against it. The subject is the plumbing (the flight's quality on SIH is
docs/px4.md's): whatever the ground station does, the vehicle ends on the ground, disarmed, the
report's numbers come from SIH's truth, and no PX4 is left running."""

import json
import subprocess
import sys

import numpy as np

from px4procs import REPO, pgrep_px4
from procs import read_truth
from groundstation.link import px4 as px4_modes


def test_demo_flies_px4_sih_and_reports_against_its_ground_truth(tmp_path):
    report = tmp_path / "report.json"
    r = subprocess.run([sys.executable, "-m", "groundstation.cli", "demo", "--px4", "--headless", "--duration", "15",
                        "--report", str(report), "--set", f"log.dir='{tmp_path}'"],
                       capture_output=True, text=True, cwd=REPO, timeout=240)
    assert r.returncode == 0, r.stderr
    assert "sim-vehicle ready: px4=" in r.stderr and "px4-airframe=sih" in r.stderr
    (out,) = tmp_path.glob("demo-*")
    assert pgrep_px4(out / "px4") == []
    assert "Ready for takeoff!" in (out / "px4" / "px4.log").read_text()
    t = read_truth(out / "truth.csv")
    flying = (t["armed"] == 1) & (-t["z_m"] > 0.2)
    assert px4_modes.OFFBOARD in set(t["custom_mode"].astype(int))
    assert np.all(t["fx_n"] == 0) and np.all(t["tx_nm"] == 0)  # SIH takes no external force
    duration = np.ptp(t["t_mono_s"][flying])
    assert flying.sum() / duration > 40  # HIL_STATE_QUATERNION raised from 25 to 50 Hz
    result = json.loads(report.read_text())
    assert result["pushes_s"] == [] and result["scenario"] is None
    assert abs(result["max_height_m"] - float(np.max(-t["z_m"]))) < 1e-3  # measured on SIH's truth
    assert result["max_height_m"] > 0.5
    assert result["landed_ok"]  # on the ground, disarmed, ground station landed
