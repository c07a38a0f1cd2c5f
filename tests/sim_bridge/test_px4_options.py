"""`sim-vehicle --px4` and `groundstation demo --px4` without a PX4: every wrong build folder or
option is one line and exit 2, before anything starts (the real PX4 runs are tests_px4/)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from sim_bridge.params import load_config
from sim_bridge.px4_sitl import AIRFRAMES, Px4Error, Px4Ports, Px4Sitl, airframe, find_build

REPO = Path(__file__).resolve().parents[2]


def run(*args: str, env_build: str | None = None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "PX4_BUILD_DIR"}
    if env_build is not None:
        env["PX4_BUILD_DIR"] = env_build
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=REPO, env=env, timeout=60)


def one_line_error(r: subprocess.CompletedProcess, prog: str, text: str) -> None:
    assert r.returncode == 2 and r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{prog}: error: ") and text in lines[0], r.stderr


def fake_build(root: Path) -> Path:
    """The layout find_build checks (bin/px4 executable, etc/init.d-posix/rcS)."""
    (root / "bin").mkdir(parents=True)
    (root / "bin" / "px4").write_text("")
    (root / "bin" / "px4").chmod(0o755)
    (root / "etc" / "init.d-posix").mkdir(parents=True)
    (root / "etc" / "init.d-posix" / "rcS").write_text("")
    return root


@pytest.mark.parametrize("argv, env_build, text", [
    (["--px4"], None, "no PX4 build given: pass --px4 DIR or set PX4_BUILD_DIR"),
    (["--px4"], "", "no PX4 build given"),
    (["--px4", "/nonexistent/px4"], None, "PX4 build folder /nonexistent/px4 does not exist"),
    (["--px4", "/nonexistent/px4", "--scenario", "fig4"], None, "--scenario is an option of the built-in simulator"),
    (["--px4", "/nonexistent/px4", "--count", "2"], None, "with --px4, PX4 SITL is the vehicle"),
    (["--px4-airframe", "sih"], None, "--px4-airframe needs --px4"),
    (["--px4-param", "COM_OF_LOSS_T=0.3"], None, "--px4-param needs --px4"),
    (["--px4", "/nonexistent/px4", "--px4-param", "COM_OF_LOSS_T"], None, "expected NAME=VALUE"),
    (["--px4", "/nonexistent/px4", "--px4-airframe", "nope"], None, "airframe 'nope': expected one of sih, none_iris"),
    (["--px4", "/nonexistent/px4", "--px4-speed", "0"], None, "expected a factor > 0"),
    # --airframe: PX4 flies the built-in simulator's physics (sim_bridge.hil)
    (["--px4", "/nonexistent/px4", "--airframe", "iris", "--scenario", "fig4"], None,
     "PX4 build folder /nonexistent/px4 does not exist"),
    (["--px4", "/nonexistent/px4", "--airframe", "iris", "--px4-airframe", "sih"], None, "SIH flies its own physics"),
    (["--px4", "/nonexistent/px4", "--airframe", "iris", "--px4-speed", "2"], None, "the HIL simulator's clock is the wall clock"),
    (["--px4", "/nonexistent/px4", "--airframe", "nope"], None, "[vehicle] airframe: no such airframe 'nope'"),
    (["--px4", "/nonexistent/px4", "--airframe", "iris", "--scenario", "nope"], None, "nope"),
    (["--px4", "/nonexistent/px4", "--airframe", "iris", "--hand", "nowhere"], None, "--hand 'nowhere': expected HOST:PORT"),
    (["--px4", "/nonexistent/px4", "--airframe", "iris", "--mavlink", "udpout:127.0.0.1:14540"], None,
     "--mavlink is an option of the built-in simulator"),
    (["--px4", "/nonexistent/px4", "--airframe", "iris", "--count", "2"], None, "with --px4, PX4 SITL is the vehicle"),
])
def test_sim_vehicle_px4_errors_are_one_line(argv, env_build, text):
    one_line_error(run("-m", "sim_bridge.cli", *argv, env_build=env_build), "sim-vehicle", text)


def test_a_folder_without_px4_is_not_a_build(tmp_path):
    one_line_error(run("-m", "sim_bridge.cli", "--px4", str(tmp_path)), "sim-vehicle", "is not a PX4 SITL build")
    one_line_error(run("-m", "sim_bridge.cli", "--px4", env_build=str(tmp_path)), "sim-vehicle", "make px4_sitl_default")


def test_find_build_takes_the_path_then_the_environment(tmp_path, monkeypatch):
    build = fake_build(tmp_path / "build" / "px4_sitl_default")
    monkeypatch.setenv("PX4_BUILD_DIR", str(build))
    assert find_build() == build.resolve()
    assert find_build(str(build)) == build.resolve()
    with pytest.raises(Px4Error, match="is not a PX4 SITL build"):
        find_build(tmp_path)


@pytest.mark.parametrize("argv, text", [
    (["--scenario", "fig4"], "PX4 SIH takes no external force"),
    (["--mocap", "sim"], "fly on --mocap vehicle"),
    (["--vehicles", "2"], "one PX4 at a time"),
    (["--airframe", "iris", "--mocap", "vehicle"], "PX4 flies on the simulated mocap stream (--mocap sim)"),
    (["--airframe", "iris", "--vehicles", "2"], "one PX4 at a time"),
    (["--airframe", "nope"], "--airframe nope: no such airframe (one of heavy, iris, quad, small"),
])
def test_demo_px4_refuses_what_sih_cannot_do(argv, text):
    one_line_error(run("-m", "groundstation.cli", "demo", "--px4", "/nonexistent/px4", "--headless", *argv),
                   "groundstation", text)


def test_airframes_and_ports():
    assert airframe("sih") is AIRFRAMES["sih"] and airframe("sih").is_sih
    assert airframe("sih").environment() == {"PX4_SIM_MODEL": "sihsim_quadx", "PX4_SYS_AUTOSTART": "10040",
                                             "PX4_SIMULATOR": "sihsim"}
    assert airframe("none_iris").environment() == {"PX4_SIM_MODEL": "none_iris", "PX4_SYS_AUTOSTART": "10016"}
    # SIH is ready to take off on its own; an airframe flown by our simulator once its startup script is
    # done (a mocap lab's PX4 has no position before the ground station's ODOMETRY)
    assert airframe("sih").ready_text == "Ready for takeoff!"
    assert airframe("none_iris").ready_text == "Startup script returned successfully"
    custom = airframe("gz_x500:4001:gz")
    assert (custom.sim_model, custom.autostart, custom.simulator, custom.is_sih) == ("gz_x500", 4001, "gz", False)
    with pytest.raises(Px4Error, match="MODEL:AUTOSTART"):
        airframe("x500:four")
    p = Px4Ports(3)
    assert (p.offboard_udp, p.offboard_local_udp, p.gcs_udp, p.display_udp, p.simulator_tcp) == (14543, 14583, 14550, 19413, 4563)


def test_an_instance_whose_simulator_port_is_taken_is_busy_for_an_airframe_that_needs_one(tmp_path):
    build = fake_build(tmp_path / "build")
    n = 7  # away from the instances a PX4 run on this machine picks first
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as other_simulator:
        other_simulator.bind(("127.0.0.1", Px4Ports(n).simulator_tcp))
        other_simulator.listen()
        with pytest.raises(Px4Error, match=f"instance {n} is busy"):
            Px4Sitl(build, "none_iris", instance=n).reserve()
        sih = Px4Sitl(build, "sih", instance=n)  # SIH connects to no simulator
        assert sih.reserve() == Px4Ports(n)
        sih._release()


def test_demo_px4_with_an_airframe_flies_the_simulators_physics_and_tells_the_ground_station_its_mass(tmp_path):
    from groundstation import config as gs_config
    from groundstation.demo import DemoOptions, _sim_commands, told_what_it_weighs
    from sim_bridge import px4_run

    cfg = gs_config.load()
    opts = DemoOptions(px4="/builds/px4", airframe="iris", mocap_port=15123)
    # the HIL ready line says what a user would weigh, as the built-in simulator's does
    px4 = Px4Sitl(fake_build(tmp_path / "build"), "none_iris", instance=9, workdir=tmp_path / "px4")
    px4.reserve()
    px4.workdir = tmp_path / "px4"
    hil = SimpleNamespace(config=load_config(airframe="iris"), hand_address=None)  # what ready_line reads of HilSimulator
    try:
        ready = px4_run.ready_line(px4, 1, None, hil)
    finally:
        px4._release()
    assert " airframe=iris mass_kg=1.5 inertia_kg_m2=0.029125,0.029125,0.055225 " in ready
    weighed = told_what_it_weighs(cfg, ready)
    assert weighed.vehicle.mass_kg == 1.5 and weighed.origin("vehicle.mass_kg") == "the iris airframe, weighed"
    users = gs_config.load(overrides=["vehicle.mass_kg=1.4"])
    assert told_what_it_weighs(users, ready).vehicle.mass_kg == 1.4  # a mass the user set stays theirs
    (cmd,) = _sim_commands(cfg, opts, REPO / "config" / "scenarios" / "fig4.toml", tmp_path)
    text = " ".join(cmd)
    assert "--px4 /builds/px4 " in text and "--airframe iris" in text and "--mocap 127.0.0.1:15123" in text
    assert f"--scenario {REPO / 'config' / 'scenarios' / 'fig4.toml'}" in text and f"--truth-log {tmp_path / 'truth.csv'}" in text


async def test_a_reserved_instance_that_never_started_is_released_by_stop(tmp_path):
    build = fake_build(tmp_path / "build")
    n = 8
    first = Px4Sitl(build, "none_iris", instance=n)
    first.reserve()  # what sim-vehicle does before its simulator listens; then the simulator failed
    with pytest.raises(Px4Error, match=f"instance {n} is busy"):
        Px4Sitl(build, "none_iris", instance=n).reserve()
    assert await first.stop() is None
    second = Px4Sitl(build, "none_iris", instance=n)
    assert second.reserve() == Px4Ports(n)
    await second.stop()
