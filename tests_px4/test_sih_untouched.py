"""Issue 11's "never wander": PX4 SIH on its own (GNSS-grade) estimate, `--mocap vehicle`, the
shipped switching rule (0.3 N, 0.3 s), nobody touching it, for five minutes. Either the force
estimate is quiet enough to stay at 0 false switches, or the noise-floor guard keeps the
admittance off and says so in one line; in neither case does the hold drift off."""

import numpy as np
from px4procs import STALL_TOLERANT

from groundstation import flightlog
from groundstation.link import px4 as px4_modes

HOVER_S = 300.0


def test_five_minutes_untouched_on_sih_it_never_wanders(px4procs):
    px4procs.vehicle()
    # five minutes on a shared 2-core machine: PX4's pose stream paused 0.26 s once (a mocap-loss
    # landing at 0.25 s), which is not this test's subject
    gs = px4procs.daemon("--duration", str(HOVER_S), *STALL_TOLERANT)
    gs.wait_status(lambda s: s["mode"] == "position", 60)
    assert gs.wait(HOVER_S + 90) == 0, "".join(gs.stderr)
    last = gs.last
    assert last["mode"] == "landed" and last["armed"] is False
    modes = [s["mode"] for s in gs.statuses]
    assert "interaction" not in modes and "failsafe" not in modes
    held = [s for s in gs.statuses if s["mode"] == "position"]
    assert len(held) >= HOVER_S - 20
    guarded = all(not s["admittance_enabled"] for s in held)
    if guarded:  # the one clear line, with the noise floor and the smallest safe threshold
        assert "admittance stays off" in held[-1]["admittance_note"] and held[-1]["safe_threshold_n"] > 0.3
    events = px4procs.events()
    assert "force noise floor" in events
    t = px4procs.read_truth(settle_s=1.0)
    height = -t["z_m"]
    assert height[-1] < 0.05 and t["armed"][-1] == 0
    # what the ground station holds is the vehicle's own (GNSS-grade) estimate: the reference never
    # moves, and the pose stays at it; the truth wanders as far as EKF2's estimate is off the truth
    log = flightlog.read(next(px4procs.tmp.glob("flight-*.csv")))
    in_hold = np.array(log["mode"]) == "position"
    ref = np.column_stack([np.array(log[c], float)[in_hold] for c in ("xr_m", "yr_m", "zr_m")])
    pose = np.column_stack([np.array(log[c], float)[in_hold] for c in ("x_m", "y_m", "z_m")])
    assert np.ptp(ref, axis=0).max() < 0.01
    hold_error = np.linalg.norm((pose - ref)[:, :2], axis=1)
    assert np.sqrt(np.mean(hold_error ** 2)) < 0.1
    t_log = np.array(log["t_s"])[in_hold]
    rows = (t["t_mono_s"] >= t_log[0]) & (t["t_mono_s"] <= t_log[-1])
    xy = np.column_stack([t["x_m"][rows], t["y_m"][rows]])
    ekf_off = np.column_stack([np.interp(t["t_mono_s"][rows], t_log, pose[:, k]) for k in (0, 1)]) - xy
    wander = np.linalg.norm(xy - np.median(xy, axis=0), axis=1)
    ekf_spread = np.linalg.norm(ekf_off - np.median(ekf_off, axis=0), axis=1)
    assert wander.max() < ekf_spread.max() + 0.15
    print(f"SIH untouched {HOVER_S:.0f} s: guard {'held' if guarded else 'not needed'}, "
          f"noise floor {held[-1]['noise_floor_n']} N, safe threshold {held[-1]['safe_threshold_n']} N, "
          f"hold error RMS {np.sqrt(np.mean(hold_error ** 2)):.3f} m, reference moved {np.ptp(ref, axis=0).max():.4f} m, "
          f"truth wander max {wander.max():.3f} m (EKF2 off the truth by up to {ekf_spread.max():.3f} m about its median), "
          f"rows {len(log['t_s'])}")
