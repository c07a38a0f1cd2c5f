"""Several vehicles in one sim-vehicle process (--count/--first/--fleet-size), over real UDP sockets."""

from __future__ import annotations

import asyncio
import csv
import json
import math
import os
import random
import re
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"  # before pymavlink's mavutil is imported
from pymavlink import mavutil  # noqa: E402

from sim_bridge.fleet import Fleet, body_name, grid_position, truth_log_path, vehicle_config  # noqa: E402
from sim_bridge.mocap_servers import NAT_CONNECT, NAT_FRAMEOFDATA, NAT_HEADER, NatNetServer, QualisysServer  # noqa: E402
from sim_bridge.params import SimConfig, SimConfigError, override  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
SIM = [sys.executable, "-m", "sim_bridge.cli"]
MOCAP_FORMAT = struct.Struct("<4sBBHIId3d4d")  # docs/sim_mocap_protocol.md


def udpin_block(n: int, offset: int = 0) -> tuple[int, list]:
    """(base, n pymavlink udpin connections on 127.0.0.1 ports base+offset .. base+offset+n-1)."""
    for _ in range(100):
        base = random.randint(20000, 60000)
        conns = []
        try:
            for i in range(n):
                conns.append(mavutil.mavlink_connection(f"udpin:127.0.0.1:{base + offset + i}", source_system=255, source_component=190))
            return base, conns
        except OSError:
            for c in conns:
                c.close()
    raise RuntimeError("no free block of UDP ports")


def receive_mocap(sock: socket.socket, duration_s: float) -> list[tuple[float, dict]]:
    """(arrival time, parsed datagram) of every mocap datagram arriving within duration_s."""
    sock.settimeout(0.05)
    found = []
    deadline = time.monotonic() + duration_s
    while time.monotonic() < deadline:
        try:
            data = sock.recv(2048)
        except TimeoutError:
            continue
        magic, _, _, name_len, seq, _, t_capture, *values = MOCAP_FORMAT.unpack_from(data)
        found.append((time.monotonic(), {"seq": seq, "t_capture": t_capture, "position": values[:3], "name": data[80:].decode()}))
    return found


def drain(sock: socket.socket) -> None:
    sock.setblocking(False)
    try:
        while True:
            sock.recv(2048)
    except BlockingIOError:
        pass
    sock.setblocking(True)


def run_sim(*args: str, timeout_s: float = 20.0) -> subprocess.CompletedProcess:
    return subprocess.run([*SIM, *args], capture_output=True, text=True, timeout=timeout_s, cwd=REPO)


def read_truth(path: Path) -> dict[str, list[float]]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return {name: [float(r[i]) for r in rows[1:]] for i, name in enumerate(rows[0])}


def scenario_file(tmp_path: Path, start_s: float, duration_s: float) -> Path:
    path = tmp_path / "push.toml"
    path.write_text(f'name = "push"\ntime_reference = "start"\n[[push]]\nstart_s = {start_s}\nduration_s = {duration_s}\n'
                    "force_n = [1.0, 0.0, 0.0]\n")
    return path


# --- the layout of a fleet ----------------------------------------------------------------------
def test_grid_of_a_fleet_is_centred_row_major_and_independent_of_the_split() -> None:
    assert grid_position(1, 1, 1.0) == (0.0, 0.0, 0.0)
    assert [grid_position(k, 4, 1.0)[:2] for k in range(1, 5)] == [(-0.5, -0.5), (-0.5, 0.5), (0.5, -0.5), (0.5, 0.5)]
    # 5 vehicles: 3 columns, 2 rows; x north = row, y east = column
    assert [grid_position(k, 5, 2.0)[:2] for k in (1, 3, 4, 5)] == [(-1.0, -2.0), (-1.0, 2.0), (1.0, -2.0), (1.0, 0.0)]
    grid64 = {grid_position(k, 64, 1.0) for k in range(1, 65)}
    assert len(grid64) == 64 and {p[0] for p in grid64} == {p[1] for p in grid64} == {i - 3.5 for i in range(8)}


def test_per_vehicle_names_ports_ids_and_logs(config: SimConfig) -> None:
    assert [body_name("quad1", k, 3) for k in (1, 2, 3)] == ["quad1", "quad2", "quad3"]
    assert body_name("quad1", 1, 1) == "quad1" and body_name("rig", 4, 8) == "rig4" and body_name("cf07", 12, 16) == "cf12"
    assert truth_log_path("logs/truth.csv", 1, 1) == Path("logs/truth.csv")
    assert truth_log_path("logs/truth.csv", 3, 4) == Path("logs/truth_3.csv")
    c = vehicle_config(override(config, "mavlink", "sysid", 10), 3, 4)
    assert (c.mavlink.sysid, c.mavlink.url, c.mocap.body_name) == (12, "udpout:127.0.0.1:14542", "quad3")
    assert c.mocap.address == config.mocap.address  # one shared mocap stream
    assert c.mocap.seed == config.mocap.seed + 2  # independent noise per body
    assert vehicle_config(config, 1, 1) is config
    with pytest.raises(SimConfigError, match="beyond 255"):
        vehicle_config(override(config, "mavlink", "sysid", 250), 7, 8)


# --- one process, several vehicles, over UDP ------------------------------------------------------
def test_three_of_a_fleet_of_four_answer_on_their_ports_with_their_ids_bodies_and_spawn_points(mocap_socket: socket.socket) -> None:
    base, conns = udpin_block(3, offset=1)  # vehicles 2..4 send to base+1 .. base+3
    mocap_port = mocap_socket.getsockname()[1]
    proc = subprocess.Popen(
        [*SIM, "--count", "3", "--first", "2", "--fleet-size", "4", "--mavlink", f"udpout:127.0.0.1:{base}",
         "--mocap", f"127.0.0.1:{mocap_port}", "--duration", "8", "--json-stats", "--natnet", "127.0.0.1:0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
    )  # fmt: skip
    try:
        ready = proc.stdout.readline()
        assert re.fullmatch(
            rf"sim-vehicle ready: count=3 first=2 fleet=4 sysids=2-4 mavlink=udpout:127\.0\.0\.1:{base + 1}\(\+k-2\) "
            rf"mocap=udp://127\.0\.0\.1:{mocap_port} bodies=quad2\.\.quad4 airframe=quad mass_kg=1\.08 "
            rf"inertia_kg_m2=0\.0118,0\.0124,0\.0221 scenario=none natnet=udp://127\.0\.0\.1:\d+\n",
            ready,
        ), ready
        stats = [json.loads(proc.stdout.readline()) for _ in range(3)]  # one object per vehicle
        assert [(s["sysid"], s["body"], s["position_ned_m"][:2]) for s in stats] == [
            (2, "quad2", [-0.5, 0.5]), (3, "quad3", [0.5, -0.5]), (4, "quad4", [0.5, 0.5])
        ]  # fmt: skip
        grid = {2: (-0.5, 0.5), 3: (0.5, -0.5), 4: (0.5, 0.5)}
        for k, conn in zip((2, 3, 4), conns):
            hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=3.0)
            assert hb is not None and (hb.get_srcSystem(), hb.get_srcComponent(), hb.autopilot) == (k, 1, 12)
            pos = conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=1.0)
            assert (pos.get_srcSystem(), pos.x, pos.y, pos.z) == (k, *grid[k], 0.0)
            # it answers on its own port, as its own system
            conn.mav.command_long_send(k, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                       mavutil.mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)
            home = conn.recv_match(type="HOME_POSITION", blocking=True, timeout=1.0)
            assert (home.get_srcSystem(), home.x, home.y) == (k, *grid[k])
        drain(mocap_socket)
        frames = receive_mocap(mocap_socket, 2.0)
    finally:
        proc.terminate()
        out, err = proc.communicate(timeout=10)
        for c in conns:
            c.close()
    assert proc.returncode == 0 and err == ""
    by_body: dict[str, list[dict]] = {}
    for _, f in frames:
        by_body.setdefault(f["name"], []).append(f)
    assert sorted(by_body) == ["quad2", "quad3", "quad4"]
    for k in (2, 3, 4):
        got = by_body[f"quad{k}"]
        assert len(got) == pytest.approx(200, abs=8)  # 100 Hz each, in one shared stream
        seqs = [f["seq"] for f in got]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
        mean = [sum(f["position"][i] for f in got) / len(got) for i in range(3)]
        assert mean == pytest.approx([*grid[k], 0.0], abs=0.001)  # on the 4-vehicle grid, noise 0.5 mm
    # one capture instant for all bodies: the same capture times
    assert {f["t_capture"] for f in by_body["quad2"][5:-5]} <= {f["t_capture"] for f in by_body["quad4"]}


def test_scenario_on_pushes_only_the_vehicles_listed(tmp_path: Path, mocap_socket: socket.socket) -> None:
    base, conns = udpin_block(3)
    try:
        proc = run_sim(
            "--count", "3", "--mavlink", f"udpout:127.0.0.1:{base}", "--mocap", f"127.0.0.1:{mocap_socket.getsockname()[1]}",
            "--scenario", str(scenario_file(tmp_path, 0.3, 0.4)), "--scenario-on", "2",
            "--truth-log", str(tmp_path / "truth.csv"), "--duration", "1.0",
        )  # fmt: skip
    finally:
        for c in conns:
            c.close()
    assert proc.returncode == 0, proc.stderr
    assert "scenario=push scenario-on=2" in proc.stdout
    assert not (tmp_path / "truth.csv").exists()
    for k in (1, 2, 3):
        truth = read_truth(tmp_path / f"truth_{k}.csv")
        assert len(truth["t_sim_s"]) > 80
        pushed = [t for t, fx in zip(truth["t_sim_s"], truth["fx_n"]) if fx != 0.0]
        if k == 2:
            assert set(f for f in truth["fx_n"] if f) == {1.0}  # world NED, N
            assert pushed[0] == pytest.approx(0.31, abs=0.006) and pushed[-1] == pytest.approx(0.70, abs=0.006)
        else:
            assert pushed == [] and set(truth["fy_n"]) == set(truth["fz_n"]) == {0.0}


def test_stagger_shifts_each_vehicles_scenario_by_k_minus_1_times_s(tmp_path: Path, mocap_socket: socket.socket) -> None:
    base, conns = udpin_block(3)
    try:
        proc = run_sim(
            "--count", "3", "--mavlink", f"udpout:127.0.0.1:{base}", "--mocap", f"127.0.0.1:{mocap_socket.getsockname()[1]}",
            "--scenario", str(scenario_file(tmp_path, 0.2, 0.2)), "--stagger", "0.3",
            "--truth-log", str(tmp_path / "truth.csv"), "--duration", "1.3",
        )  # fmt: skip
    finally:
        for c in conns:
            c.close()
    assert proc.returncode == 0, proc.stderr
    for k in (1, 2, 3):
        truth = read_truth(tmp_path / f"truth_{k}.csv")
        pushed = [t for t, fx in zip(truth["t_sim_s"], truth["fx_n"]) if fx != 0.0]
        start_s = 0.2 + (k - 1) * 0.3
        assert pushed[0] == pytest.approx(start_s + 0.01, abs=0.006), k
        assert pushed[-1] == pytest.approx(start_s + 0.2, abs=0.006), k


def test_mocap_rate_360_hz_keeps_its_average_and_true_capture_times(mocap_socket: socket.socket) -> None:
    base, conns = udpin_block(2)
    proc = subprocess.Popen(
        [*SIM, "--count", "2", "--mocap-rate", "360", "--mavlink", f"udpout:127.0.0.1:{base}",
         "--mocap", f"127.0.0.1:{mocap_socket.getsockname()[1]}", "--duration", "6"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
    )  # fmt: skip
    try:
        assert proc.stdout.readline().startswith("sim-vehicle ready: count=2 ")
        time.sleep(0.3)
        drain(mocap_socket)
        frames = receive_mocap(mocap_socket, 2.0)
    finally:
        proc.terminate()
        proc.communicate(timeout=10)
        for c in conns:
            c.close()
    for name in ("quad1", "quad2"):
        got = [(arrival, f) for arrival, f in frames if f["name"] == name]
        # paced by the wall clock (loosely: under the suite's load a process can starve ~0.2 s);
        # the rate itself is judged on the capture times below
        rate_hz = (len(got) - 1) / (got[-1][0] - got[0][0])
        assert rate_hz == pytest.approx(360.0, rel=0.15)
        # captured on the 1 kHz physics steps at or after each k / 360 s: 2 or 3 ms apart, 1/360 s on average
        captures = [f["t_capture"] for _, f in got]
        gaps_ms = {round((b - a) * 1000.0, 3) for a, b in zip(captures, captures[1:])}
        assert gaps_ms <= {2.0, 3.0}
        assert (captures[-1] - captures[0]) / (len(captures) - 1) == pytest.approx(1.0 / 360.0, rel=0.005)


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--count", "0"], "--count must be >= 1, got 0"),
        (["--count", "two"], "argument --count: invalid int value: 'two'"),
        (["--first", "0"], "--first must be >= 1, got 0"),
        (["--count", "3", "--first", "3", "--fleet-size", "4"], "--first 3 + --count 3 - 1 = 5 is beyond --fleet-size 4"),
        (["--count", "2", "--mavlink", "udpout:127.0.0.1:65535"], "--mavlink 'udpout:127.0.0.1:65535': port 65535 + 1 = 65536 is beyond 65535"),
        (["--count", "3", "--hand", "127.0.0.1:65534"], "--hand '127.0.0.1:65534': port 65534 + 2 = 65536 is beyond 65535"),
        (["--count", "3", "--sysid", "254"], "vehicle 3: sysid 254 + 2 = 256 is beyond 255"),
        (["--scenario-on", "1"], "--scenario-on needs --scenario"),
        (["--scenario", "push_x", "--scenario-on", "1,x"], "--scenario-on '1,x': expected comma-separated vehicle numbers"),
        (["--scenario", "push_x", "--count", "4", "--scenario-on", "5"], "--scenario-on 5: not a vehicle of the fleet 1..4"),
        (["--scenario", "push_x", "--stagger", "-1"], "--stagger must be >= 0, got -1.0"),
        (["--stagger", "2"], "--stagger needs --scenario"),
        (["--mocap-rate", "0"], "[mocap] rate_hz: must be > 0.0, got 0.0"),
    ],
)
def test_bad_fleet_options_print_one_error_line_and_exit_2(args: list[str], expected: str) -> None:
    proc = run_sim(*args)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.startswith(f"sim-vehicle: error: {expected}") and proc.stderr.count("\n") == 1, proc.stderr


# --- in process: shared tasks, pose servers with every body ----------------------------------------
async def test_a_fleet_runs_on_two_shared_tasks_and_its_pose_servers_carry_every_body(config: SimConfig) -> None:
    base, conns = udpin_block(5)
    cfg = override(config, "mavlink", "url", f"udpout:127.0.0.1:{base}")
    fleet = Fleet(cfg, count=5)
    natnet = NatNetServer("127.0.0.1", 0, fleet.body_names)
    qualisys = QualisysServer("127.0.0.1", 0, fleet.body_names, cfg.mocap.rate_hz)
    fleet.pose_servers.extend([natnet, qualisys])
    tasks_before = len(asyncio.all_tasks())
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", 0))
    client.setblocking(False)
    try:
        async with fleet:
            assert len(asyncio.all_tasks()) - tasks_before == 2  # physics + telemetry, whatever the count
            assert natnet.body_names == qualisys.body_names == ["calibration_wand", "quad1", "quad2", "quad3", "quad4", "quad5"]
            client.sendto(NAT_HEADER.pack(NAT_CONNECT, 0), natnet.address)
            reader, writer = await asyncio.open_connection(*qualisys.address)
            await reader.readexactly(struct.unpack("<I", await reader.readexactly(4))[0] - 4)  # "connected"
            command = b"StreamFrames AllFrames 6D\0"
            writer.write(struct.pack("<II", 8 + len(command), 1) + command)
            size, kind = struct.unpack("<II", await asyncio.wait_for(reader.readexactly(8), 2.0))
            qtm = await reader.readexactly(size - 8)
            assert kind == 3  # data
            natnet_frame = None
            deadline = time.monotonic() + 2.0
            while natnet_frame is None and time.monotonic() < deadline:
                try:
                    data = client.recv(65535)
                except BlockingIOError:
                    await asyncio.sleep(0.005)
                    continue
                if NAT_HEADER.unpack_from(data)[0] == NAT_FRAMEOFDATA:
                    natnet_frame = data
            writer.close()
    finally:
        client.close()
        for c in conns:
            c.close()
    grid = [grid_position(k, 5, cfg.fleet.spacing_m) for k in range(1, 6)]
    # QTM 6D: per body position (mm, Z-up: x north, y west, z up) + rotation matrix
    count = struct.unpack_from("<I", qtm, 16 + 8)[0]
    assert count == 6
    for i, (x, y, _) in enumerate(grid, start=1):
        px, py, pz = struct.unpack_from("<3f", qtm, 16 + 8 + 8 + 48 * i)
        assert (px, py, pz) == pytest.approx((1000 * x, -1000 * y, 0.0), abs=3.0)
    # NatNet: rigid bodies id, position (m, Y-up: x north, y up, z east), quaternion, error, params
    offset = 4 + 12
    assert struct.unpack_from("<I", natnet_frame, offset)[0] == 6
    for i, (x, y, _) in enumerate(grid, start=1):
        body_id, px, py, pz, *_, params = struct.unpack_from("<I3f4ffH", natnet_frame, offset + 4 + 38 * i)
        assert body_id == i + 1 and params & 1
        assert (px, py, pz) == pytest.approx((x, 0.0, y), abs=0.003)


def test_vehicle_numbers_must_fit_the_fleet(config: SimConfig) -> None:
    with pytest.raises(SimConfigError, match="beyond --fleet-size 3"):
        Fleet(config, count=2, first=3, fleet_size=3)
    fleet = Fleet(config, count=2, first=3, fleet_size=4)
    assert [(v.sysid, v.body_name, v.sim.spawn_ned_m) for v in fleet.vehicles] == [
        (3, "quad3", (0.5, -0.5, 0.0)), (4, "quad4", (0.5, 0.5, 0.0))
    ]  # fmt: skip
    assert math.isclose(fleet.vehicles[1].sim.quad.position_ned_m[1], 0.5)
