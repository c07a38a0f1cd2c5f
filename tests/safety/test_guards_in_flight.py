"""The guards of the control loop in flight (lockstep against the simulator's physics): a crossing
that was not a push leaves no drift, the runaway guard, the noise-floor guard, and the windowed
estimator watchdog with bursty outliers."""


import numpy as np

from groundstation import config
from groundstation.types import Mode, Pose
from lockstep import Lockstep
from sim_bridge.params import load_config
from sim_bridge.scenario import Push, Scenario

CFG = config.load()


def flight(pushes, cfg=CFG, sim=None):
    ls = Lockstep(cfg, sim or load_config(), Scenario("test", pushes=tuple(pushes)))
    ls.take_off_and_settle()
    return ls


def events(ls):
    return [text for _, text in ls.loop.events]


def test_a_crossing_shorter_than_the_dwell_leaves_the_reference_where_it_was():
    # 0.8 N for 0.25 s: |f̂| is over the threshold for less than the 0.3 s dwell
    ls = flight([Push(12.0, 0.25, (0.8, 0.0, 0.0), ramp_s=0.02)])
    hold = ls.loop.admittance.position_ned_m.copy()
    t0 = ls.clock.origin_s
    ls.run_until(t0 + 12.3, stop=lambda s: s.loop._speculating)
    assert ls.loop._speculating  # the reference was already yielding to it ...
    moved = 0.0
    while ls.loop._speculating and ls.t_s < t0 + 13.0:  # ... until the crossing ended
        ls.run_until(ls.t_s + 0.005)
        moved = max(moved, float(np.linalg.norm(ls.loop.admittance.position_ned_m - hold)))
    ls.run_until(t0 + 16.0)
    assert "interaction" not in ls.trace.mode
    assert moved > 0.002
    np.testing.assert_allclose(ls.loop.admittance.position_ned_m, hold, atol=1e-9)  # back on the hold point
    assert np.linalg.norm(ls.quad.position_ned_m - hold) < 0.02


def test_the_runaway_guard_stops_a_push_into_the_geofence_and_says_so_once():
    cfg = CFG.replace("safety", geofence_max_ned_m=[1.0, 4.5, 0.0])
    ls = flight([Push(12.0, 8.0, (1.0, 0.0, 0.0), ramp_s=0.2)], cfg)
    ls.run_until(ls.clock.origin_s + 21.0)
    ev = events(ls)
    assert sum("reference at the geofence" in e for e in ev) == 1
    guard = [e for e in ev if e.startswith("runaway guard: reference against the geofence")]
    assert len(guard) == 1 and guard[0].endswith(", holding")
    assert ls.loop.mode == Mode.POSITION
    t = np.array(ls.trace.t_s) - ls.clock.origin_s
    inter = np.array(ls.trace.mode) == "interaction"
    assert t[inter].max() < 20.0  # ended by the guard, while the hand still pushed
    assert np.array(ls.trace.ref)[:, 0].max() <= 1.0 + 1e-9


def test_a_noise_floor_too_close_to_the_threshold_keeps_the_admittance_off():
    """A pose source that wanders (the GNSS-grade estimate of PX4's SIH, --mocap vehicle): smooth,
    so no innovation is an outlier, but its apparent accelerations read as a force of a few tenths
    of a newton that the switching rule would take for a push."""
    ls = Lockstep(CFG, load_config(), Scenario("test", pushes=(Push(12.0, 2.0, (1.0, 0.0, 0.0), ramp_s=0.2),)))
    step = ls.loop.step

    def wandering(pose, now_s, vehicle):
        if pose is not None:
            t = pose.t_s
            wander = np.array([0.008 * np.sin(2 * np.pi * 1.1 * t), 0.006 * np.sin(2 * np.pi * 0.7 * t + 1.0), 0.0])
            pose = Pose(pose.t_s, pose.position_ned_m + wander, pose.q_frd_to_ned, pose.body, pose.received_s)
        return step(pose, now_s, vehicle)

    ls.loop.step = wandering
    ls.take_off_and_settle()
    nf = ls.loop.noise_floor
    assert nf is not None and nf.safe_threshold_n > CFG.switching.threshold_n
    assert not ls.loop.admittance_enabled
    assert "admittance stays off" in ls.loop.admittance_note
    assert f"{nf.safe_threshold_n:.2f} N" in ls.loop.admittance_note
    assert not any(e.startswith("estimator unhealthy") for e in events(ls))  # nothing an outlier
    ls.run_until(ls.clock.origin_s + 16.0)
    assert "interaction" not in ls.trace.mode  # the push is resisted, never followed
    assert not ls.loop.set_admittance_enabled(ls.t_s, True)  # the operator cannot override it...
    assert any(e.startswith("admittance NOT enabled") for e in events(ls))
    ok, _ = ls.loop.retune(ls.t_s, "switching", {"threshold_n": round(nf.safe_threshold_n + 0.05, 2)})
    assert ok and ls.loop.set_admittance_enabled(ls.t_s, True)  # ...except by a threshold above the floor


def test_bursts_of_outliers_trip_the_watchdog_and_it_holds_then_lands():
    ls = flight([])
    step = ls.loop.step
    t_start = ls.t_s

    def bursty(pose, now_s, vehicle):
        # 0.2 s of poses 3 cm off, then 0.08 s of good ones: never 0.5 s of outliers in a row
        if pose is not None and (now_s - t_start) % 0.28 < 0.2 and now_s > t_start + 1.0:
            pose = Pose(pose.t_s, pose.position_ned_m + np.array([0.03, 0.0, 0.0]), pose.q_frd_to_ned, pose.body)
        return step(pose, now_s, vehicle)

    ls.loop.step = bursty
    ls.run_until(t_start + 4.0)
    ev = events(ls)
    assert any(e.startswith("estimator unhealthy") for e in ev)
    assert ls.loop.mode in (Mode.FAILSAFE, Mode.LANDED) and "estimator unhealthy" in ls.loop.failsafe_reason


def test_rare_single_outliers_do_not_trip_it():
    ls = flight([])
    step = ls.loop.step
    count = {"n": 0}

    def rare(pose, now_s, vehicle):
        if pose is not None:
            count["n"] += 1
            if count["n"] % 25 == 0:  # one pose in 25 far off (a marker swap now and then)
                pose = Pose(pose.t_s, pose.position_ned_m + np.array([0.03, 0.0, 0.0]), pose.q_frd_to_ned, pose.body)
        return step(pose, now_s, vehicle)

    ls.loop.step = rare
    ls.run_until(ls.t_s + 5.0)
    assert ls.loop.mode == Mode.POSITION
    assert not any(e.startswith("estimator unhealthy") for e in events(ls))
