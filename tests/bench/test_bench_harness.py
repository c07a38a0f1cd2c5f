"""The benchmark harness flies the real daemon and simulator and reads its figures back; the
figures' values are the benchmark's business, their meaning and consistency are checked here."""

import os

import pytest

from bench import scale
from bench.fleet_flight import fly


def test_a_measured_flight_reports_consistent_figures():
    r = fly(2, 200.0, 2.0)
    assert r["vehicles"] == 2 and r["sim_processes"] == 1
    assert r["modes"] == ["position"]  # the window is all hover
    # the ground station ticks on every mocap frame: 200 setpoints a second per vehicle
    assert abs(r["rate_hz_min"] - 200.0) < 10.0 and abs(r["rate_hz_mean"] - 200.0) < 10.0
    assert r["ticks"] >= 0.9 * 2 * 200 * r["window_s"]
    assert 0.0 < r["tick_p50_ms"] <= r["tick_p99_ms"] <= r["tick_max_ms"]
    assert 0.0 < r["cpu_percent"] < 200.0 and r["sim_cpu_percent"] > 0.0
    # a fleet is shared out over the daemon's workers (one per core): their CPU counts, per tick
    assert r["workers"] == min(2, os.cpu_count())
    expected = r["cpu_percent"] / 100.0 * r["window_s"] * 1e3 / r["ticks"]
    assert r["cpu_ms_per_vehicle_tick"] == pytest.approx(expected, rel=0.05)


def test_holding_100_hz_needs_every_vehicle_at_rate_and_p99_below_5_ms():
    rows = [{"vehicles": 1, "rate_hz_min": 100.0, "tick_p99_ms": 1.0},
            {"vehicles": 4, "rate_hz_min": 99.5, "tick_p99_ms": 4.9},
            {"vehicles": 16, "rate_hz_min": 97.0, "tick_p99_ms": 2.0},  # one vehicle short of rate
            {"vehicles": 32, "rate_hz_min": 100.0, "tick_p99_ms": 7.0}]  # too slow
    assert [scale.holds(r) for r in rows] == [True, True, False, False]
    assert scale.max_vehicles(rows) == 4
    assert scale.max_vehicles(rows[2:]) == 0
    # a fleet flown under SCHED_FIFO counts for that scheduling only, and its row says so
    fifo = [dict(rows[0], vehicles=16, sched="fifo", workers=2, rate_hz_mean=100.0, tick_p50_ms=1.0, tick_max_ms=3.0,
                 cpu_percent=100.0, sim_cpu_percent=30.0, sim_processes=1)]
    assert scale.max_vehicles(rows + fifo) == 4 and scale.max_vehicles(rows + fifo, "fifo") == 16
    text = scale.table(fifo)
    assert " 16 | fifo   |" in text and "under SCHED_FIFO: 16" in text


def test_the_report_names_the_machine_the_command_and_each_target():
    from bench import run, tui_attached, ukf

    est = ukf.run(60)
    assert est["equal"] and est["ukf_speedup"] > 1.0
    row = {"vehicles": 1, "mocap_rate_hz": 200.0, "window_s": 2.0, "rate_hz_min": 200.0, "rate_hz_mean": 200.0,
           "tick_p50_ms": 0.5, "tick_p99_ms": 0.9, "tick_max_ms": 2.0, "ticks": 400, "cpu_percent": 20.0,
           "sim_cpu_percent": 10.0, "sim_processes": 1, "modes": ["position"]}
    window = {"ticks": 1000, "p50_ms": 0.8, "max_ms": 2.0, "modes": ["position"], "daemon_cpu_percent": 8.0}
    attached = {"window_s": 2.0, "cycles": 1, "terminal": "100x30", "tui_drawn_kb_s": 40.0,
                "headless": dict(window, p99_ms=1.0, tui_cpu_percent=None),
                "tui": dict(window, p99_ms=1.2, tui_cpu_percent=12.0)}
    result = {"machine": run.machine(), "quick": True, "duration_s": 1.0, "ukf": est, "ukf_speedup": est["ukf_speedup"],
              "tick_latency": [dict(row, cpu_ms_per_vehicle_tick=0.2)], "tick_p50_ms_200hz": 0.3,
              "tick_p99_ms_200hz": 0.45, "cpu_ms_per_vehicle_tick": 0.3,
              "scale": [dict(row, mocap_rate_hz=100.0, vehicles=4)], "max_vehicles_100hz": 4,
              "tui_attached": attached, "tui_p99_ratio": tui_attached.p99_ratio(attached)}
    text = run.markdown(result, "groundstation bench --quick")
    assert "cores" in result["machine"] and "`groundstation bench --quick`" in text
    lines = run.targets(result)
    assert "≤ 0.5 ms" in lines[1] and lines[1].endswith(": met (0.450 ms)")
    assert "≤ 0.25 ms" in lines[2] and lines[2].endswith("NOT met (0.300 ms)")
    # beside it, the flight with the daemon holding the CPUs awake, when this user may ask for that
    polled = run.targets(dict(result, cpu_ms_per_vehicle_tick_polling=0.2, tick_p99_ms_200hz_polling=0.7))
    assert polled[2].endswith("NOT met (0.300 ms); with [host] cpu_latency_us = 0: met (0.200 ms)")
    assert polled[1].endswith(": met (0.450 ms); with [host] cpu_latency_us = 0: NOT met (0.700 ms)")
    assert "NOT met" in lines[3] and "N measured holding 100 Hz with p99 < 5 ms: 4" in lines[3]
    assert lines[4].endswith("met (1.200 vs 1.000 ms, 1.20×)") and "NOT" not in lines[4]
    for heading in ("## Estimator step", "## Tick latency", "## Scale", "## Tick latency with the operator's screen"):
        assert heading in text
    assert "p99 with the TUI / headless: 1.20 (target ≤ 1.5)" in tui_attached.table(attached)
    assert "NOT met (the flight did not reach hover)" in run.targets(dict(result, tui_p99_ratio=None))[4]


def test_quick_json_keeps_its_keys_and_adds_the_cpu_per_vehicle_tick(tmp_path, monkeypatch):
    """`bench --quick --json`: the keys scripts read, from a run whose flights are stubbed."""
    import json

    from bench import run, scale as scale_mod, tick_latency, tui_attached, ukf

    def flown(n, rate, window):
        return {"vehicles": n, "mocap_rate_hz": rate, "window_s": window, "rate_hz_min": rate, "rate_hz_mean": rate,
                "tick_p50_ms": 0.3, "tick_p99_ms": 0.4, "tick_max_ms": 1.0, "ticks": 100, "cpu_percent": 5.0,
                "cpu_ms_per_vehicle_tick": 0.2, "sim_cpu_percent": 3.0, "sim_processes": 1, "workers": 0,
                "modes": ["position"]}

    real = ukf.run
    monkeypatch.setattr(ukf, "run", lambda steps: real(60))
    monkeypatch.setattr(tick_latency, "run", lambda w: [flown(1, r, w) for r in tick_latency.RATES_HZ])
    monkeypatch.setattr(scale_mod, "run", lambda w, sizes: [flown(n, 100.0, w) for n in sizes])
    # the SCHED_FIFO fleets too: flown for real they took 30 s of the suite and starved the tests beside them
    monkeypatch.setattr(scale_mod, "run_realtime", lambda w, sizes: [dict(flown(n, 100.0, w), sched="fifo", tick_p99_ms=9.0)
                                                                     for n in sizes])
    monkeypatch.setattr(tui_attached, "run", lambda w, c: {"failed": "stubbed"})
    monkeypatch.setattr(tui_attached, "table", lambda r: "")
    monkeypatch.setattr(tui_attached, "p99_ratio", lambda r: None)
    out = tmp_path / "bench.json"
    assert run.main(["--quick", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    for key in ("ukf_speedup", "tick_p50_ms_200hz", "tick_p99_ms_200hz", "max_vehicles_100hz", "cpu_ms_per_vehicle_tick",
                "tick_p99_ms_200hz_polling", "cpu_ms_per_vehicle_tick_polling"):
        assert key in data, key
    assert data["cpu_ms_per_vehicle_tick"] == 0.2 and data["max_vehicles_100hz"] == 32
    assert data["max_vehicles_100hz_realtime"] == 0  # its fleets flew, and none held p99 < 5 ms
    assert data["cpu_ms_per_vehicle_tick_polling"] is None  # the stubbed run flew no polling flight


def test_the_polling_flight_is_a_row_of_its_own_and_never_taken_for_the_default():
    from bench import tick_latency

    row = {"vehicles": 1, "mocap_rate_hz": 200.0, "rate_hz_mean": 200.0, "ticks": 400, "tick_p50_ms": 0.5,
           "tick_p99_ms": 0.9, "tick_max_ms": 2.0, "cpu_percent": 20.0, "cpu_ms_per_vehicle_tick": 1.0}
    rows = [dict(row, idle="halt", floor_ms_per_tick=0.1), dict(row, idle="poll", cpu_ms_per_vehicle_tick=0.5)]
    assert tick_latency.row(rows, 200.0)["cpu_ms_per_vehicle_tick"] == 1.0
    assert tick_latency.row(rows, 200.0, "poll")["cpu_ms_per_vehicle_tick"] == 0.5
    assert tick_latency.row(rows, 100.0) is None
    text = tick_latency.table(rows)
    assert [line.split("|")[1].strip() for line in text.splitlines()[2:4]] == ["halt", "poll"]
    assert "poll = the daemon holding [host] cpu_latency_us = 0" in text


def test_a_fleet_that_cannot_be_flown_is_a_row_saying_why():
    from bench import tick_latency

    row = {"vehicles": 64, "mocap_rate_hz": 100.0, "failed": "v3: failsafe: no mocap pose for 0.12 s; PX4 AUTO.LAND"}
    assert not scale.holds(row) and scale.max_vehicles([row]) == 0
    assert "did not reach hover: v3: failsafe" in scale.table([row])
    assert "did not reach hover" in tick_latency.table([row])
    # a fleet that hovered but left hover inside the window does not hold either
    assert not scale.holds({"vehicles": 8, "rate_hz_min": 100.0, "tick_p99_ms": 1.0, "modes": ["failsafe", "position"]})


def test_the_machine_floor_answers_every_datagram_and_is_reported_beside_the_daemon():
    from bench import tick_latency, wakeup_floor

    r = wakeup_floor.measure(200.0, 1.0)
    assert abs(r["datagrams"] - 200.0 * r["window_s"]) <= 0.1 * 200.0 * r["window_s"]
    assert 0.0 < r["cpu_ms_per_datagram"] < 5.0  # per datagram, not per window
    row = {"vehicles": 1, "mocap_rate_hz": 200.0, "rate_hz_mean": 200.0, "ticks": 400, "tick_p50_ms": 0.5,
           "tick_p99_ms": 0.9, "tick_max_ms": 2.0, "cpu_percent": 20.0, "cpu_ms_per_vehicle_tick": 1.0}
    header, _, line = tick_latency.table([dict(row, floor_ms_per_tick=0.072)]).splitlines()[:3]
    assert header.endswith("| machine floor ms") and line.split("|")[-1].strip() == "0.072"
