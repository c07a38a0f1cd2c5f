"""Four simulated vehicles flown at once by one daemon over real UDP; one of them is pushed."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from groundstation import flightlog, report
from groundstation.config import load
from procs import REPO, WEIGHED, Procs, free_udp_ports, wait_status

N = 4
PUSHED = 3


@pytest.fixture
def procs(tmp_path):
    p = Procs(tmp_path)
    yield p
    p.close()


def test_four_vehicles_fly_and_only_the_pushed_one_enters_interaction(procs, tmp_path):
    base = free_udp_ports(N + 1)  # the vehicles' ports and, after them, the mocap port
    procs.mocap_port = base + N
    scenario = procs.scenario((12.0, 2.0, (1.0, 0.0, 0.0)))
    sim = subprocess.Popen(
        [sys.executable, "-m", "sim_bridge.cli", "--mavlink", f"udpout:127.0.0.1:{base}",
         "--mocap", f"127.0.0.1:{procs.mocap_port}", "--truth-log", str(procs.truth), "--count", str(N),
         "--scenario", str(scenario), "--scenario-on", str(PUSHED)],
        stdout=subprocess.PIPE, text=True, cwd=REPO)
    procs.children.append(sim)
    assert sim.stdout.readline().startswith("sim-vehicle ready")
    daemon = subprocess.Popen(
        [sys.executable, "-m", "groundstation.cli", "daemon", "--vehicles", str(N), "--json", "--duration", "20",
         "--set", f"link.url=udpin:127.0.0.1:{base}", "--mocap", f"sim:127.0.0.1:{procs.mocap_port}",
         "--set", f"log.dir='{tmp_path}'", *WEIGHED],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    procs.children.append(daemon)

    seen: dict[int, dict] = {}

    def all_hovering(status: dict) -> bool:
        seen[status["sysid"]] = status
        return len(seen) == N and all(s["mode"] == "position" for s in seen.values())

    wait_status(daemon, all_hovering, 40.0)
    assert sorted(seen) == [1, 2, 3, 4]
    assert {s["body"] for s in seen.values()} == {f"quad{k}" for k in range(1, N + 1)}
    # each vehicle flies on its own body's poses: its estimate sits on its own spawn point of the
    # 2 × 2 grid (1 m apart), not on another vehicle's
    positions = np.array([seen[k]["position"][:2] for k in range(1, N + 1)])
    assert np.linalg.norm(positions - [[-0.5, -0.5], [-0.5, 0.5], [0.5, -0.5], [0.5, 0.5]], axis=1).max() < 0.05
    assert all(s["mocap"]["rate_hz"] > 90 for s in seen.values())
    daemon.communicate(timeout=60)  # reads its status lines to the end
    assert daemon.returncode == 0
    procs.close()  # the simulator writes its truth logs out

    cfg = load()
    for k in range(1, N + 1):
        log = flightlog.read(next(tmp_path.glob(f"flight-*-v{k}.csv")))
        modes = set(log["mode"])
        assert "landed" in modes
        if k == PUSHED:
            assert "interaction" in modes
        else:
            assert "interaction" not in modes, f"vehicle {k} was not pushed but switched"
        latency = np.array(log["tick_latency_ms"])
        assert np.isfinite(latency).sum() > 1000  # pose-driven ticks, each timed
    r = report.evaluate(next(tmp_path.glob(f"flight-*-v{PUSHED}.csv")), tmp_path / f"truth_{PUSHED}.csv", None, cfg)
    assert r["takeoff_ok"] and r["landed_ok"]
    assert len(r["interaction_intervals"]) == 1 and r["false_switches"] == 0
    assert r["detect_delay_s"][0] <= 0.3 + 0.2
    assert r["apparent_mass_kg"] == pytest.approx(0.5, rel=0.2)
    quiet = report.evaluate(next(tmp_path.glob("flight-*-v1.csv")), tmp_path / "truth_1.csv", None, cfg)
    # the quiet vehicle is not moved by its neighbour's push; it hovers at 7-14 mm RMS here (eight
    # runs: four simulators and the daemon share two cores), where a push would move it metres
    assert quiet["interaction_intervals"] == [] and quiet["hover_rms_m"] < 0.02


def test_two_vehicles_on_one_shared_link_each_obey_their_own_sysid(procs, tmp_path):
    """Two vehicles behind one UDP endpoint (as behind one radio): one connection, demultiplexed by
    sysid; each flies on its own body and counts the other's frames as foreign."""
    port = procs.mav_port
    body2 = tmp_path / "quad2.toml"
    body2.write_text('[mocap]\nbody_name = "quad2"\n')
    for sysid, extra in ((1, []), (2, ["--config", str(body2)])):
        sim = subprocess.Popen(
            [sys.executable, "-m", "sim_bridge.cli", "--mavlink", f"udpout:127.0.0.1:{port}", "--sysid", str(sysid),
             "--mocap", f"127.0.0.1:{procs.mocap_port}", "--truth-log", str(tmp_path / f"truth{sysid}.csv"), *extra],
            stdout=subprocess.PIPE, text=True, cwd=REPO)
        procs.children.append(sim)
        assert sim.stdout.readline().startswith("sim-vehicle ready")
    fleet = tmp_path / "shared.toml"
    fleet.write_text(f'[link]\nurl = "udpin:127.0.0.1:{port}"\nforward_odometry = false\n'
                     '[[vehicles]]\nsysid = 1\nbody_name = "quad1"\n[[vehicles]]\nsysid = 2\nbody_name = "quad2"\n')
    daemon = subprocess.Popen(
        [sys.executable, "-m", "groundstation.cli", "daemon", "--config", str(fleet), "--json", "--duration", "13",
         "--mocap", f"sim:127.0.0.1:{procs.mocap_port}", "--set", f"log.dir='{tmp_path}'"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    procs.children.append(daemon)
    seen: dict[int, dict] = {}

    def both_hovering(status: dict) -> bool:
        seen[status["sysid"]] = status
        return len(seen) == 2 and all(s["mode"] == "position" for s in seen.values())

    wait_status(daemon, both_hovering, 40.0)
    for sysid, status in seen.items():
        link = status["link"]
        assert link["heartbeats"] >= 3 and link["foreign"] > 100 and link["bad_data"] == 0
        assert status["position"][2] == pytest.approx(-1.0, abs=0.05)
    daemon.communicate(timeout=40)
    assert daemon.returncode == 0
    procs.close()  # the simulators write their truth logs out
    for sysid in (1, 2):
        truth = report.read_truth(tmp_path / f"truth{sysid}.csv")
        assert truth["z_m"].min() == pytest.approx(-1.0, abs=0.08)  # each flew (its own setpoints) ...
        assert truth["armed"][-1] == 0  # ... and landed


def test_forwarding_odometry_on_a_shared_link_is_refused(tmp_path):
    fleet = tmp_path / "shared.toml"
    fleet.write_text('[[vehicles]]\nsysid = 1\nbody_name = "quad1"\n[[vehicles]]\nsysid = 2\nbody_name = "quad2"\n')
    res = subprocess.run([sys.executable, "-m", "groundstation.cli", "daemon", "--config", str(fleet)],
                         capture_output=True, text=True, timeout=30, cwd=REPO)
    assert res.returncode == 2
    assert "forward_odometry" in res.stderr and "shared by sysids 1, 2" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_building_a_fleet_leaves_one_blas_thread():
    """OpenBLAS's spinning worker threads would take a core from the loop and the simulator."""
    from threadpoolctl import threadpool_info

    from groundstation.fleet import build

    base = free_udp_ports(2)
    cfg = load(overrides=[f"link.url=udpin:127.0.0.1:{base}", "mocap.address=127.0.0.1:0"]).with_fleet(2)
    fleet = build(cfg, log=False)
    try:
        assert len(fleet) == 2
        blas = [i for i in threadpool_info() if i["user_api"] == "blas"]
        assert blas and all(i["num_threads"] == 1 for i in blas)
    finally:
        for rt in fleet.runtimes:
            rt.link.close()
