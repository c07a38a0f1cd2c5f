"""Issue 11's "never wander": PX4 SIH on its own (GNSS-grade) estimate, `--mocap vehicle`, the
shipped switching rule (0.3 N, 0.3 s), nobody touching it, for five minutes. Either the force
estimate is quiet enough to stay at 0 false switches, or the noise-floor guard keeps the
admittance off and says so in one line; in neither case does the hold drift off."""

import numpy as np

from groundstation import flightlog
from groundstation.link import px4 as px4_modes

HOVER_S = 300.0


def test_five_minutes_untouched_on_sih_it_never_wanders(px4procs):
    px4procs.vehicle()
    gs = px4procs.daemon("--duration", str(HOVER_S))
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
    hold = np.isin(t["custom_mode"].astype(int), [px4_modes.OFFBOARD]) & (height > 0.8)
    xy = np.column_stack([t["x_m"][hold], t["y_m"][hold]])
    wander = np.linalg.norm(xy - np.median(xy, axis=0), axis=1)
    assert wander.max() < 0.3  # GNSS-grade: the vehicle's own estimate, not the truth, is what it holds
    assert height[-1] < 0.05 and t["armed"][-1] == 0
    log = flightlog.read(next(px4procs.tmp.glob("flight-*.csv")))
    print(f"SIH untouched {HOVER_S:.0f} s: guard {'held' if guarded else 'not needed'}, "
          f"noise floor {held[-1]['noise_floor_n']} N, safe threshold {held[-1]['safe_threshold_n']} N, "
          f"wander max {wander.max():.3f} m, RMS {np.sqrt(np.mean(wander ** 2)):.3f} m, rows {len(log['t_s'])}")
