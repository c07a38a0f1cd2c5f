"""The mocap adapters against real protocol peers on loopback, through the real client libraries:
the simulated vehicle's QTM RT server (qtm-rt client, TCP) and NatNet server (natnet client, UDP
unicast and multicast), and libmotioncapture's own mock backend in its worker thread.

Each checks: the body is picked by name (a decoy body is served first), the pose converted to NED
matches the trajectory at the pose's capture time, frames the server skipped count as dropped,
untracked frames as one tracking-lost event, and rate and latency are reported.
"""

import asyncio
import socket
import time

import numpy as np
import pytest
import qtm_rt
from natnet import NatNetClient
from peer_helpers import FramePump, collect, free_port, true_pose

from groundstation.config import ConfigError
from groundstation.mocap.libmotioncapture import LibMotionCaptureMocap, parse_address
from groundstation.mocap import natnet as natnet_adapter
from groundstation.mocap.natnet import NatNetMocap
from groundstation.mocap.qualisys import QualisysMocap, body_names
from sim_bridge.mocap_servers import DECOY_BODY, NatNetServer, QualisysServer

LATENCY_S = 0.005


def check_poses(poses, pump: FramePump, tol_m=0.004):
    """Every pose equals the trajectory at its capture time (mapped onto the sim clock)."""
    for pose in poses:
        p, q = true_pose(pose.t_s - pump.t0)
        np.testing.assert_allclose(pose.position_ned_m, p, atol=tol_m)
        assert min(np.abs(pose.q_frd_to_ned - q).max(), np.abs(pose.q_frd_to_ned + q).max()) < 0.01
        assert pose.body == "quad1"


async def test_qualisys_through_qtm_rt():
    server = QualisysServer("127.0.0.1", free_port(socket.SOCK_STREAM), "quad1", 100.0)
    await server.start()
    pump = FramePump([server], LATENCY_S, skip=(60, 61, 62), lost=range(100, 105))
    adapter = QualisysMocap(f"127.0.0.1:{server.address[1]}", "quad1", latency_s=LATENCY_S)
    try:
        pumping = asyncio.create_task(pump.run(200))
        await adapter.start()
        poses = await collect(adapter, 150)
        await pumping
        await asyncio.sleep(0.05)
        # QTM's clock is mapped onto ours by the fastest frame so far (RemoteClock): on a loaded machine
        # the first frames can all come late, and their capture times with them (9 mm off once, in a suite)
        check_poses(poses[20:], pump)
        s = adapter.stats
        assert s.dropped == 3 and s.tracking_lost == 1 and s.bad_packets == 0, s.as_dict()
        assert s.other_bodies >= 150  # the decoy, in every frame
        assert 80 < s.rate_hz < 120, s.as_dict()
        assert 0.004 < s.latency_s < 0.02, s.as_dict()  # the configured 5 ms + the delay beyond the fastest frame
    finally:
        adapter.close()
        await server.stop()


async def test_qualisys_protocol_and_body_choice():
    """The raw client: version negotiation, 6D settings as XML, 6D frames in mm; a wrong body name
    is a config error that lists what QTM has."""
    server = QualisysServer("127.0.0.1", free_port(socket.SOCK_STREAM), "quad1", 100.0)
    await server.start()
    pump = FramePump([server], LATENCY_S)
    try:
        pumping = asyncio.create_task(pump.run(30))
        conn = await qtm_rt.connect("127.0.0.1", server.address[1], version="1.25")
        assert conn is not None
        assert await conn.qtm_version() == b"QTM Version is 2024.2 (sim-vehicle)"
        assert body_names(await conn.get_parameters(["6d"])) == [DECOY_BODY, "quad1"]
        packets = []
        await conn.stream_frames(components=["6d"], on_packet=packets.append)
        await asyncio.sleep(0.2)
        await conn.stream_frames_stop()
        info, bodies = packets[-1].get_6d()
        assert info.body_count == 2
        (x, y, z), _ = bodies[1]
        p, _ = true_pose(packets[-1].timestamp * 1e-6)
        np.testing.assert_allclose([x, -y, -z], p * 1000.0, atol=0.5)  # mm, Z up
        conn.disconnect()
        assert await qtm_rt.connect("127.0.0.1", server.address[1], version="1.99") is None  # refused
        with pytest.raises(ConfigError, match="has: calibration_wand, quad1"):
            await QualisysMocap(f"127.0.0.1:{server.address[1]}", "quad7").start()
        await pumping
    finally:
        await server.stop()


@pytest.mark.parametrize("multicast", [False, True], ids=["unicast", "multicast"])
async def test_natnet_through_the_natnet_client(multicast):
    port = free_port(pair=True)
    group = "239.255.42.99" if multicast else None
    server = NatNetServer("127.0.0.1", port, "quad1", multicast_group=group)
    pump = FramePump([server], LATENCY_S, skip=(60, 61, 62), lost=range(100, 105))
    await server.start(pump.sim_clock)
    adapter = NatNetMocap(f"127.0.0.1:{port}", "quad1", "auto", "127.0.0.1", group or "")
    try:
        pumping = asyncio.create_task(pump.run(200))
        await adapter.start()
        poses = await collect(adapter, 140)
        await pumping
        await asyncio.sleep(0.05)
        check_poses(poses[60:], pump)  # after the clock rate is measured (0.5 s of frames)
        s = adapter.stats
        assert s.dropped == 3 and s.tracking_lost == 1 and s.bad_packets == 0, s.as_dict()
        assert 80 < s.rate_hz < 120, s.as_dict()
        assert 0.004 < s.latency_s < 0.02, s.as_dict()
        assert server.stats["foreign_packets"] == 0
    finally:
        adapter.close()
        await server.stop()


async def test_natnet_raw_client_and_body_choice(monkeypatch):
    monkeypatch.setattr(natnet_adapter, "MODELDEF_TIMEOUT_S", 0.6)
    port = free_port()
    server = NatNetServer("127.0.0.1", port, "quad1")
    await server.start()
    client = NatNetClient("127.0.0.1", "127.0.0.1", command_port=port, data_port=port + 1, use_multicast=False)
    descriptions = []
    client.on_data_description_received_event.handlers.append(descriptions.append)
    try:
        await asyncio.get_running_loop().run_in_executor(None, client.connect, 2.0)
        info = client.server_info
        assert str(info.nat_net_protocol_version) == "3.1.0.0" and info.application_name == "Motive (sim-vehicle)"
        client.request_modeldef()
        for _ in range(50):
            client.update_sync()
            if descriptions:
                break
            await asyncio.sleep(0.02)
        assert [(rb.name, rb.id_num) for rb in descriptions[0].rigid_bodies] == [(DECOY_BODY, 1), ("quad1", 2)]
        with pytest.raises(ConfigError, match="has: calibration_wand, quad1"):
            await NatNetMocap(f"127.0.0.1:{port}", "quad7", local_address="127.0.0.1").start()
        # garbage on the command port (the sim's own mocap datagrams, in the demo) is ignored
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(b"GSMC\x01\x01\x05\x00" + bytes(80), ("127.0.0.1", port))
        await asyncio.sleep(0.05)
        assert server.stats["foreign_packets"] == 1
    finally:
        client.shutdown()
        await server.stop()


async def test_libmotioncapture_mock_in_a_worker_thread():
    """The real library's static mock backend: a body 1 m up, yawed 90° (to +y, left, in its Z-up
    world) is NED (1, -2, -1) nose west; waitForNextFrame() never stalls the event loop."""
    spec = "mock:rigid_bodies=quad1(1,2,1,0.7071068,0,0,0.7071068);other(0,0,0,1,0,0,0)"
    assert parse_address(spec) == ("mock", {"rigid_bodies": "quad1(1,2,1,0.7071068,0,0,0.7071068);other(0,0,0,1,0,0,0)"})
    assert parse_address("vicon:10.0.0.2") == ("vicon", {"hostname": "10.0.0.2"})
    adapter = LibMotionCaptureMocap(spec, "quad1")
    lags = []

    async def ticker():
        nxt = time.monotonic()
        while True:
            nxt += 0.005
            await asyncio.sleep(max(nxt - time.monotonic(), 0))
            lags.append(time.monotonic() - nxt)

    tick = asyncio.create_task(ticker())
    try:
        await adapter.start()
        poses = await collect(adapter, 30)
    finally:
        tick.cancel()
        adapter.close()
    np.testing.assert_allclose(poses[-1].position_ned_m, [1, -2, -1], atol=1e-6)
    np.testing.assert_allclose(np.abs(poses[-1].q_frd_to_ned), [0.7071068, 0, 0, 0.7071068], atol=1e-6)
    assert poses[-1].q_frd_to_ned[3] * poses[-1].q_frd_to_ned[0] < 0  # yaw −90°: west
    assert max(lags) < 0.05  # the loop kept ticking at 200 Hz while the worker waited for frames
    assert adapter.stats.rate_hz > 50 and adapter.stats.latency_s is None


async def test_libmotioncapture_missing_body_is_tracking_lost():
    adapter = LibMotionCaptureMocap("mock:rigid_bodies=other(0,0,0,1,0,0,0)", "quad1")
    await adapter.start()
    await asyncio.sleep(0.15)
    adapter.close()
    assert adapter.stats.tracking_lost == 1 and adapter.stats.frames == 0
    with pytest.raises(ConnectionError, match="nosuch"):
        await LibMotionCaptureMocap("nosuch", "quad1").start()
