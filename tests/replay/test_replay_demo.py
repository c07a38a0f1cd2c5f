"""The issue's check on a real flight: `groundstation demo` over UDP between processes (the `gentle`
scenario: a 0.45 N push, then a 1 N one), replayed from its flight log. With the recorded parameters
the replay is identical to 1e-9; with a 0.6 N threshold it switches less, and says so; its .tlog
alone replays the same switches, close but not bit-exact; plot overlays the replay."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from groundstation.cli import main
from groundstation.replay import engine, figures, inputlog, tlog
from groundstation import config
from procs import REPO, free_udp_port

KEYS = {"switches", "false_switches", "detect_delay_s", "noise_floor_n"}


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("demo")
    res = subprocess.run(
        [sys.executable, "-m", "groundstation.cli", "demo", "--headless", "--scenario", "gentle", "--duration", "23",
         "--mavlink-port", str(free_udp_port()), "--mocap-port", str(free_udp_port()), "--set", f"log.dir='{tmp}'"],
        capture_output=True, text=True, timeout=120, cwd=REPO)
    assert res.returncode == 0, res.stderr[-3000:]
    return next(tmp.glob("demo-*"))


def _replay(capsys, *argv) -> tuple[str, str]:
    code = main(["replay", *map(str, argv)])
    out, err = capsys.readouterr()
    assert code == 0, err
    return out, err


def test_replay_with_the_recorded_parameters_is_identical(demo, capsys):
    out, err = _replay(capsys, demo / "flight.inputs", "--json")
    result = json.loads(out)
    assert set(result) == {"recorded", "replayed"}
    assert set(result["recorded"]) == KEYS and set(result["replayed"]) == KEYS | {"max_force_difference_n"}
    assert result["replayed"]["max_force_difference_n"] <= 1e-9
    assert {k: result["replayed"][k] for k in KEYS} == result["recorded"]
    assert result["recorded"]["switches"] == 4 and result["recorded"]["false_switches"] == 0  # both pushes
    assert result["recorded"]["noise_floor_n"] > 0
    assert "identical (≤ 1e-9)" in err
    # the flight's own loop said the same noise floor, to the events line's three decimals
    said = float(re.search(r"force noise floor (\d\.\d+) N", (demo / "flight.events.txt").read_text()).group(1))
    assert abs(result["recorded"]["noise_floor_n"] - said) <= 0.0005 + 0.00005


def test_a_higher_threshold_switches_less_and_says_so(demo, capsys, tmp_path):
    replayed_csv = tmp_path / "threshold-0.6.csv"
    out, _ = _replay(capsys, demo, "--set", "switching.threshold_n=0.6", "--out", replayed_csv)
    assert "replayed with switching.threshold_n = 0.6" in out
    assert "identical (≤ 1e-9)" in out  # the recorded parameters are checked first
    switches = next(line for line in out.splitlines() if line.startswith("switches")).split()
    assert switches[1:] == ["4", "2"]  # recorded, replayed: the gentle push no longer switches
    out, _ = _replay(capsys, demo / "flight.csv", "--set", "switching.threshold_n=0.6", "--json")
    r = json.loads(out)
    assert r["replayed"]["switches"] < r["recorded"]["switches"]
    assert r["replayed"]["detect_delay_s"][0] is None and r["replayed"]["false_switches"] == 0
    assert r["replayed"]["max_force_difference_n"] == 0.0  # the threshold does not touch the estimator

    # the replay as a flight log, drawn over the recorded one
    from groundstation import flightlog

    rows = flightlog.read(replayed_csv)
    assert len(rows["t_s"]) == len(flightlog.read(demo / "flight.csv")["t_s"])
    assert "interaction" in (tmp_path / "threshold-0.6.events.txt").read_text()
    png = tmp_path / "overlay.png"
    assert main(["plot", str(demo / "flight.csv"), "--overlay", str(replayed_csv), "--out", str(png)]) == 0
    import matplotlib.image

    assert matplotlib.image.imread(png)[..., :3].std() > 0.05


def test_the_tlog_alone_replays_the_same_switches_not_bit_exact(demo, capsys):
    exact = inputlog.read(demo / "flight.inputs")
    weighed = exact.config.vehicle
    sets = [f"vehicle.mass_kg={weighed.mass_kg}", f"vehicle.inertia_kg_m2={list(weighed.inertia_kg_m2)}"]
    cfg = config.load(None, sets)
    inputs, recorded, found = tlog.read(demo / "flight.tlog", cfg, cfg.switching)
    assert "take-off at" in found and "landing inferred at" in found
    from_tlog = engine.replay(inputs, cfg)
    from_inputs = engine.replay(exact, exact.config)
    spans = [report_spans(r) for r in (from_tlog, from_inputs)]
    assert len(spans[0]) == len(spans[1]) == 2
    assert np.max(np.abs(np.array(spans[0]) - np.array(spans[1]))) <= 0.05  # a tick or so
    agreement = figures.airborne_agreement(from_tlog, from_inputs)
    rms, worst = _numbers(agreement)
    # float32 poses and commands, the ticks' times from when their setpoints were logged (1-3 ms late),
    # the accelerometer's times from the .tlog's TIMESYNC (0.07-0.13 ms off the flight's): measured
    # 0.0009-0.032 N RMS and 0.003-0.12 N at worst over nine flights (the code before this round's
    # included: 0.021-0.026 N RMS), the mode one tick apart on 21-30 ticks of ~1480
    assert rms < 0.05 and worst < 0.3, agreement
    out, err = _replay(capsys, demo / "flight.tlog", "--json", *[a for s in sets for a in ("--set", s)])
    r = json.loads(out)
    assert r["replayed"]["switches"] == r["recorded"]["switches"] == 4  # recorded: the flight CSV beside it
    assert "not bit-exact" in err


def report_spans(run: engine.Run) -> list[tuple[float, float]]:
    from groundstation.report import intervals

    return intervals(run.t_s, run.mode == "interaction")


def _numbers(agreement: str) -> tuple[float, float]:
    """(RMS, max) |Δf̂| from figures.airborne_agreement's line."""
    worst = float(agreement.split("max |Δf̂| ")[1].split(" N")[0])
    rms = float(agreement.split("RMS ")[1].split(" N")[0])
    return rms, worst
