"""The PX4 SIH truth recorder over real UDP: a socket playing SIH's display link sends what PX4 sends
there; the recorder asks for its rates and writes the project's truth CSV in local NED."""

from __future__ import annotations

import asyncio
import csv
import math
import os
import socket

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from sim_bridge.px4_truth import EARTH_RADIUS_M, Px4TruthRecorder  # noqa: E402
from sim_bridge.truthlog import LOG_COLUMNS  # noqa: E402

mavlink = mavutil.mavlink
LAT0_E7, LON0_E7, ALT0_MM = 473977420, 85455940, 488000  # SIH's default origin
LOITER = (3 << 24) | (4 << 16)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def recv_command(px4: socket.socket, mav) -> object:
    loop = asyncio.get_running_loop()
    while True:
        data = await asyncio.wait_for(loop.sock_recv(px4, 2048), 2.0)
        for msg in mav.parse_buffer(data) or []:
            if msg.get_type() == "COMMAND_LONG":
                return msg


async def test_rows_in_local_ned_with_px4s_clock_arming_and_mode(tmp_path):
    path, port = tmp_path / "truth.csv", free_port()
    rec = Px4TruthRecorder(path, port, rate_hz=50.0)
    await rec.start()
    px4 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    px4.bind(("127.0.0.1", 0))
    px4.setblocking(False)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.robust_parsing = True

    def send(msg) -> None:
        px4.sendto(msg.pack(mav), ("127.0.0.1", port))

    def state(dlat_e7: int, dlon_e7: int, dalt_mm: int, vx_cm_s: int, q) -> None:
        send(mavlink.MAVLink_hil_state_quaternion_message(
            0, q, 0.1, -0.2, 0.3, LAT0_E7 + dlat_e7, LON0_E7 + dlon_e7, ALT0_MM + dalt_mm, vx_cm_s, 0, 0, 0, 0, 0, 0, 0))

    try:
        send(mavlink.MAVLink_heartbeat_message(2, 12, 129, LOITER, 4, 3))
        send(mavlink.MAVLink_hil_actuator_controls_message(12_500_000, [0.5, 0.5, 0.6, 0.4] + [0.0] * 12, 129, 0))
        state(0, 0, 0, 0, [1.0, 0.0, 0.0, 0.0])
        # the recorder answers where the display link came from: HIL_STATE_QUATERNION first, then the landed state
        first = await recv_command(px4, mav)
        assert (first.command, first.param1, first.param2) == (511, 115, 20000)
        send(mavlink.MAVLink_command_ack_message(511, 0))
        second = await recv_command(px4, mav)
        assert (second.command, second.param1, second.param2) == (511, 245, 100000)
        send(mavlink.MAVLink_command_ack_message(511, 0))
        await asyncio.sleep(0.05)
        state(1000, 1000, -500, 100, [-0.9, -0.1, 0.0, -0.2])  # 1e-4 deg north and east, 0.5 m lower
        await asyncio.sleep(0.1)
        assert rec.accepted == [115, 245] and rec.rows_written == 2
    finally:
        rec.close()
        px4.close()

    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == list(LOG_COLUMNS)
    r0, r1 = ({k: float(v) for k, v in r.items()} for r in rows)
    assert (r0["x_m"], r0["y_m"], r0["z_m"]) == (0.0, 0.0, 0.0)  # the first sample is the origin
    north = math.radians(1e-4) * EARTH_RADIUS_M  # 11.12 m
    assert math.isclose(r1["x_m"], north, rel_tol=1e-6)
    assert math.isclose(r1["y_m"], north * math.cos(math.radians(LAT0_E7 * 1e-7)), rel_tol=1e-6)
    assert math.isclose(r1["z_m"], 0.5, abs_tol=1e-9)  # lower is +z (NED)
    assert r1["vx_m_s"] == 1.0 and r1["ax_m_s2"] > 0  # 1 m/s reached since the first row
    assert [round(r1[k], 6) for k in ("qw", "qx", "qy", "qz")] == [0.9, 0.1, 0.0, 0.2]  # the same rotation, w ≥ 0 (floats)
    assert math.isclose(r1["p_rad_s"], 0.1, rel_tol=1e-6) and math.isclose(r1["q_rad_s"], -0.2, rel_tol=1e-6)
    assert r1["t_sim_s"] == 12.5 and r1["t_mono_s"] > r0["t_mono_s"]  # PX4's clock; the host's
    assert (r1["armed"], r1["custom_mode"], round(r1["thrust_norm_cmd"], 6)) == (1, LOITER, 0.5)
    assert all(r1[k] == 0 for k in ("fx_n", "fy_n", "fz_n", "tx_nm", "ty_nm", "tz_nm"))
