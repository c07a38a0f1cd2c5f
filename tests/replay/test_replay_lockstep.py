"""A lockstep flight recorded at the loop's boundary and replayed: with the recorded parameters the
replay reproduces every tick's f̂ and reference exactly; with a 0.6 N threshold it misses the gentle
push. The flight fuses the accelerometer and has an operator's hold, tuning and a switching change
in it, so every kind of record is replayed."""

from __future__ import annotations


import numpy as np
import pytest

from groundstation import config
from groundstation.loop import ControlLoop
from groundstation.replay import engine, figures, inputlog
from lockstep import Lockstep
from procs import WEIGHED
from sim_bridge.params import load_config
from sim_bridge.scenario import Scenario

LATE_THRESHOLD_N = 0.35  # the flight's own switching change, after both pushes


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    path = tmp_path_factory.mktemp("replay") / "flight.inputs"
    sets = [s for s in WEIGHED if s != "--set"] + ["estimator.imu_fusion=true"]
    cfg = config.load(None, sets)
    ls = Lockstep(cfg, load_config(), Scenario.load("gentle"), inputs=path)
    ls.take_off_and_settle()
    ls.run_until(ls.clock.origin_s + 18.5)
    ls.loop.retune(ls.t_s, "admittance", {"damping_ns_per_m": [0.6, 0.6, 0.6]})
    ls.loop.retune(ls.t_s, "switching", {"threshold_n": LATE_THRESHOLD_N})
    ls.run_until(ls.t_s + 0.5)
    ls.loop.hold(ls.t_s)
    ls.run_until(ls.t_s + 0.5)
    ls.land()
    ls.close()
    _, truth = ls.trace.report_columns()
    return ls, inputlog.read(path), truth


@pytest.fixture(scope="module")
def base(flight):
    """The replay with the recorded parameters."""
    _, inputs, _ = flight
    return engine.replay(inputs, inputs.config)


HIGH = ["switching.threshold_n=0.6"]


@pytest.fixture(scope="module")
def high(flight):
    """The replay with a 0.6 N threshold, as `replay --set switching.threshold_n=0.6` makes it."""
    _, inputs, _ = flight
    return engine.replay(inputs, config.overridden(inputs.config, None, HIGH), config.override_keys(None, HIGH))


def test_every_kind_of_input_is_in_the_record(flight):
    ls, inputs, _ = flight
    kinds = {type(r).__name__ for r in inputs.records}
    calls = {r.method for r in inputs.records if type(r) is inputlog.Call}
    assert kinds == {"Call", "Tick", "Imu"} and inputs.truncated is None
    assert {"__init__", "set_hover_thrust", "set_thrust_model", "takeoff", "retune", "hold", "land"} <= calls
    assert sum(type(r) is inputlog.Tick for r in inputs.records) == len(ls.trace.t_s)
    assert inputs.config == ls.cfg


def test_replay_with_the_recorded_parameters_is_identical(flight, base):
    ls, inputs, _ = flight
    recorded, replayed = engine.recorded(inputs), base
    live = np.array(ls.trace.f_hat)  # what the flying loop showed, tick by tick
    assert np.array_equal(recorded.force_ned_n, live)  # the record holds it at full precision
    assert np.max(np.abs(replayed.force_ned_n - live)) <= 1e-9
    assert np.max(np.abs(replayed.reference_ned_m - np.array(ls.trace.ref))) <= 1e-9
    assert list(replayed.mode) == ls.trace.mode
    assert replayed.noise_floor_n == ls.loop.noise_floor.dwell_floor_n
    assert "interaction" in " ".join(text for _, text in replayed.events)
    assert figures.largest_difference(replayed, recorded, "force_ned_n") == 0.0


def test_a_higher_threshold_misses_the_gentle_push(flight, high):
    _, inputs, truth = flight
    result = figures.compare(engine.recorded(inputs), high, truth)
    rec, rep = result["recorded"], result["replayed"]
    assert rec["switches"] == 4 and rep["switches"] == 2  # the 0.45 N push no longer switches
    assert rec["false_switches"] == rep["false_switches"] == 0
    assert None not in rec["detect_delay_s"] and rep["detect_delay_s"][0] is None and rep["detect_delay_s"][1] < 0.6
    assert rep["max_force_difference_n"] == 0.0  # the estimator saw the same poses and commands
    assert rec["noise_floor_n"] is None and rep["noise_floor_n"] > 0  # the ticks hold no noise floor: a replay measures it


def test_the_replays_overrides_outlast_the_flights_own_live_changes(flight, base, high):
    _, inputs, _ = flight
    assert base.threshold_n == LATE_THRESHOLD_N  # the flight's own change, replayed
    assert high.threshold_n == 0.6  # pinned by --set: the flight's change gives way
    unpinned = engine.replay(inputs, config.overridden(inputs.config, None, HIGH))
    assert unpinned.threshold_n == LATE_THRESHOLD_N


def test_estimator_parameters_change_the_estimate_and_its_noise_floor(flight, base):
    _, inputs, _ = flight
    keys = ["estimator.force_noise_n_per_sqrt_s=0.7"]
    quick = engine.replay(inputs, config.overridden(inputs.config, None, keys), config.override_keys(None, keys))
    assert quick.noise_floor_n > base.noise_floor_n  # a faster force random walk is noisier at hover
    assert figures.largest_difference(quick, base, "force_ned_n") > 0.01


def test_queries_between_the_inputs_change_nothing(flight, base, monkeypatch):
    """status() and log_values() are not recorded: asking them at any time must not change a tick."""
    _, inputs, _ = flight
    step, on_imu = ControlLoop.step, ControlLoop.on_imu

    def asking_step(self, pose, now_s, vehicle):
        self.status(now_s - 0.004)
        self.log_values(now_s + 0.002)
        return step(self, pose, now_s, vehicle)

    def asking_on_imu(self, sample):
        self.status(sample.t_s)
        on_imu(self, sample)

    monkeypatch.setattr(ControlLoop, "step", asking_step)
    monkeypatch.setattr(ControlLoop, "on_imu", asking_on_imu)
    asked = engine.replay(inputs, inputs.config)
    assert np.array_equal(asked.force_ned_n, base.force_ned_n)
    assert np.array_equal(asked.reference_ned_m, base.reference_ned_m)


def test_a_log_cut_off_mid_record_replays_what_came_before(flight, tmp_path):
    _, inputs, _ = flight
    data = inputs.path.read_bytes()
    cut = tmp_path / "cut.inputs"
    cut.write_bytes(data[:len(data) // 2 + 7])  # a crash in the middle of a write
    partial = inputlog.read(cut)
    assert "cut off at the end of the file" in partial.truncated or "has no answer" in partial.truncated
    ticks = [r for r in partial.records if type(r) is inputlog.Tick]
    replayed, recorded = engine.replay(partial, partial.config), engine.recorded(partial)
    assert len(ticks) == len(replayed.t_s) > 100
    assert np.array_equal(replayed.force_ned_n, recorded.force_ned_n)


def test_recording_costs_the_flight_nothing_it_computes(flight):
    """The same flight without a recorder: the same f̂, tick for tick."""
    ls, _, _ = flight
    plain = Lockstep(ls.cfg, load_config(), Scenario.load("gentle"))
    plain.take_off_and_settle()
    plain.run_until(plain.clock.origin_s + 12.0)
    n = len(plain.trace.f_hat)
    assert np.array_equal(np.array(plain.trace.f_hat), np.array(ls.trace.f_hat[:n]))
