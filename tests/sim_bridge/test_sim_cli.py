"""The `sim-vehicle` console script as a subprocess: ready line, MAVLink, mocap, truth log, exits."""

from __future__ import annotations

import csv
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from sim_mav_client import MavClient

SCRIPT = Path(sys.executable).with_name("sim-vehicle")
SIM_VEHICLE = str(SCRIPT) if SCRIPT.exists() else shutil.which("sim-vehicle")
TRUTH_HEADER = (
    "t_mono_s,t_sim_s,x_m,y_m,z_m,vx_m_s,vy_m_s,vz_m_s,ax_m_s2,ay_m_s2,az_m_s2,qw,qx,qy,qz,"
    "p_rad_s,q_rad_s,r_rad_s,fx_n,fy_n,fz_n,tx_nm,ty_nm,tz_nm,drag_fx_n,drag_fy_n,drag_fz_n,esc0,esc1,esc2,esc3,"
    "rotor0_rad_s,rotor1_rad_s,rotor2_rad_s,rotor3_rad_s,thrust_norm_cmd,armed,custom_mode,landed_state"
).split(",")


def start(*args: str) -> subprocess.Popen:
    return subprocess.Popen([SIM_VEHICLE, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


async def test_console_script_runs_streams_logs_and_exits_cleanly_on_sigint(
    tmp_path: Path, client: MavClient, mocap_socket: socket.socket
) -> None:
    truth_path = tmp_path / "truth.csv"
    mocap_port = mocap_socket.getsockname()[1]
    mono_before_s = time.monotonic()
    proc = start(
        "--mavlink", client.vehicle_url, "--mocap", f"127.0.0.1:{mocap_port}",
        "--scenario", "push_x", "--truth-log", str(truth_path), "--sysid", "3",
    )  # fmt: skip
    try:
        ready = proc.stdout.readline()
        assert ready.startswith("sim-vehicle ready:"), ready
        assert client.vehicle_url in ready and f"127.0.0.1:{mocap_port}" in ready
        hb = await client.recv("HEARTBEAT", 3.0)
        assert (hb.get_srcSystem(), hb.autopilot, hb.type, hb.custom_mode) == (3, 12, 2, 0x03040000)
        mocap_socket.settimeout(2.0)
        datagram = mocap_socket.recv(2048)
        assert datagram[:4] == b"GSMC" and datagram[80:] == b"quad1"
        await client.recv("ATTITUDE", 1.0)
        time.sleep(1.2)  # past a truth-log flush
        rows_while_running = truth_path.read_text().splitlines()
        assert len(rows_while_running) > 50
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
    mono_after_s = time.monotonic()
    assert proc.returncode == 0
    assert err == "" and out == ""  # no traceback, nothing after the single ready line
    with open(truth_path, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == TRUTH_HEADER
    t_sim = [float(r[1]) for r in rows[1:]]
    assert all(b - a == pytest.approx(0.01, abs=1e-6) for a, b in zip(t_sim, t_sim[1:]))
    t_mono = [float(r[0]) for r in rows[1:]]
    assert mono_before_s < t_mono[0] < t_mono[-1] < mono_after_s  # the clock is shared with us
    assert {r[-3] for r in rows[1:]} == {"0"} and {r[-2] for r in rows[1:]} == {str(0x03040000)}


def test_sigterm_and_duration_exit_0(client: MavClient, mocap_socket: socket.socket) -> None:
    mocap = f"127.0.0.1:{mocap_socket.getsockname()[1]}"
    proc = start("--mavlink", client.vehicle_url, "--mocap", mocap)
    assert proc.stdout.readline().startswith("sim-vehicle ready:")
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=10)
    assert (proc.returncode, err) == (0, "")
    started_s = time.monotonic()
    proc = start("--mavlink", client.vehicle_url, "--mocap", mocap, "--duration", "0.5")
    out, err = proc.communicate(timeout=15)
    assert (proc.returncode, err) == (0, "")
    assert out.startswith("sim-vehicle ready:") and out.count("\n") == 1
    assert time.monotonic() - started_s > 0.5


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--scenario", "no_such_scenario"], "sim-vehicle: error: scenario not found: "),
        (["--mocap", "nowhere"], "sim-vehicle: error: [mocap] address: expected HOST:PORT"),
        (["--sysid", "0"], "sim-vehicle: error: [mavlink] sysid: must be >= 1"),
    ],
)
def test_bad_arguments_print_one_error_line_and_exit_2(args: list[str], expected: str) -> None:
    proc = subprocess.run([SIM_VEHICLE, *args], capture_output=True, text=True, timeout=20)
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert proc.stderr.startswith(expected) and proc.stderr.count("\n") == 1, proc.stderr


def test_bad_config_file_prints_one_error_line_and_exits_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[vehicle]\nmass_kg = 0\n")
    proc = subprocess.run([SIM_VEHICLE, "--config", str(bad)], capture_output=True, text=True, timeout=20)
    assert proc.returncode == 2
    assert proc.stderr == "sim-vehicle: error: [vehicle] mass_kg: must be > 0.0, got 0.0\n"


def test_list_airframes_prints_one_name_per_line_and_exits_0() -> None:
    proc = subprocess.run([SIM_VEHICLE, "--list-airframes"], capture_output=True, text=True, timeout=20)
    assert (proc.returncode, proc.stderr) == (0, "")
    assert proc.stdout.splitlines() == ["heavy", "iris", "quad", "small"]


@pytest.mark.parametrize(
    ("profile", "expected"),
    [
        ("[vehicle]\nmass_kg = -1.08\n", "bad.toml: [vehicle] mass_kg: must be > 0.0, got -1.08"),
        ("[vehicle]\nrotor_direction = [1, 1, -1, 0]\n",
         "bad.toml: [vehicle] rotor_direction: must be one of [-1.0, 1.0], got 0.0"),
        ("[vehicle]\nrotor_x_frd_m = [0.1, -0.1, 0.1]\n", "bad.toml: [vehicle] rotor_x_frd_m: expected a list of 4 numbers"),
        ("[vehicle]\nmass = 1.0\n", "bad.toml: [vehicle] mass: unknown key"),
        ("[vehicle]\nphysics_rate_hz = 2000\n", "bad.toml: [vehicle] physics_rate_hz: a simulator key, not an airframe's"),
        ("[mocap]\nrate_hz = 50\n", "bad.toml: [mocap]: unknown section"),
        ("[px4]\nMC_ROLLRATE_P = 0.9\n", "bad.toml: [px4] MC_ROLLRATE_P: must be <= 0.5, got 0.9"),
    ],
)
def test_a_malformed_airframe_is_one_line_naming_the_file_and_key(tmp_path: Path, profile: str, expected: str) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(profile)
    proc = subprocess.run([SIM_VEHICLE, "--airframe", str(bad)], capture_output=True, text=True, timeout=20)
    assert (proc.returncode, proc.stdout) == (2, "")
    assert proc.stderr.startswith(f"sim-vehicle: error: {expected}") and proc.stderr.count("\n") == 1, proc.stderr


def test_an_unknown_airframe_names_the_profiles() -> None:
    proc = subprocess.run([SIM_VEHICLE, "--airframe", "hexa"], capture_output=True, text=True, timeout=20)
    assert proc.returncode == 2
    assert proc.stderr == (
        "sim-vehicle: error: [vehicle] airframe: no such airframe 'hexa' (one of heavy, iris, quad, small, or a .toml file)\n"
    )


def test_the_chosen_airframe_flies_and_is_in_the_ready_line(client: MavClient, mocap_socket: socket.socket) -> None:
    mocap = f"127.0.0.1:{mocap_socket.getsockname()[1]}"
    proc = start("--mavlink", client.vehicle_url, "--mocap", mocap, "--airframe", "small", "--duration", "0.3")
    out, err = proc.communicate(timeout=15)
    assert (proc.returncode, err) == (0, "")
    assert " body=quad1 airframe=small mass_kg=0.25 inertia_kg_m2=0.00024,0.00026,0.00043 scenario=none" in out
