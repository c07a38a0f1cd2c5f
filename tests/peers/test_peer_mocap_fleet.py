"""One mocap stream, several bodies: each adapter follows a fleet's bodies and `MocapDemux` gives
every vehicle its own body's poses, over real sockets and the real client libraries."""

import asyncio
import socket
import time

import numpy as np
import pytest
from peer_helpers import FramePump, collect, free_port, true_pose

from groundstation.mocap.demux import MocapDemux
from groundstation.mocap.natnet import NatNetMocap
from groundstation.mocap.qualisys import QualisysMocap
from groundstation.mocap.sim import SimMocap
from sim_bridge.mocap import MocapFrame, pack_mocap_datagram
from sim_bridge.mocap_servers import DECOY_BODY, DECOY_POSITION_NED_M, NatNetServer, QualisysServer

LATENCY_S = 0.005


async def fly_two_views(adapter, pump: FramePump):
    demux = MocapDemux(adapter)
    quad, wand = demux.view("quad1"), demux.view(DECOY_BODY)
    pumping = asyncio.create_task(pump.run(150))
    try:
        await quad.start()
        await wand.start()
        quad_poses, wand_poses = await asyncio.gather(collect(quad, 100), collect(wand, 100))
        await pumping
    finally:
        quad.close()
        wand.close()
    for pose in quad_poses[-40:]:
        p, _ = true_pose(pose.t_s - pump.t0)
        np.testing.assert_allclose(pose.position_ned_m, p, atol=0.004)
    assert {p.body for p in quad_poses} == {"quad1"} and {p.body for p in wand_poses} == {DECOY_BODY}
    for pose in wand_poses:
        np.testing.assert_allclose(pose.position_ned_m, DECOY_POSITION_NED_M, atol=1e-3)
    for view in (quad, wand):
        assert 80 < view.stats.rate_hz < 120, view.stats.as_dict()
    assert adapter.stats.other_bodies == 0  # both bodies of every frame are followed
    return quad, wand


async def test_qualisys_stream_demultiplexed_by_body():
    server = QualisysServer("127.0.0.1", free_port(socket.SOCK_STREAM), "quad1", 100.0)
    await server.start()
    try:
        adapter = QualisysMocap(f"127.0.0.1:{server.address[1]}", ("quad1", DECOY_BODY), latency_s=LATENCY_S)
        quad, _ = await fly_two_views(adapter, FramePump([server], LATENCY_S))
        assert 0.004 < quad.stats.latency_s < 0.02
    finally:
        await server.stop()


async def test_natnet_stream_demultiplexed_by_body():
    port = free_port(pair=True)
    server = NatNetServer("127.0.0.1", port, "quad1")
    pump = FramePump([server], LATENCY_S)
    await server.start(pump.sim_clock)
    try:
        await fly_two_views(NatNetMocap(f"127.0.0.1:{port}", ("quad1", DECOY_BODY), "auto", "127.0.0.1"), pump)
    finally:
        await server.stop()


async def test_sim_stream_counts_gaps_per_body_and_stamps_kernel_arrival():
    port = free_port()
    adapter = SimMocap(f"127.0.0.1:{port}", ("quad1", "quad2"))
    demux = MocapDemux(adapter)
    views = {name: demux.view(name) for name in ("quad1", "quad2")}
    for view in views.values():
        await view.start()
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for seq in range(50):
            t = time.time() - 0.003  # captured 3 ms before it is sent
            for k, name in enumerate(("quad1", "quad2"), 1):
                if name == "quad2" and seq in (10, 11):
                    continue  # two frames of quad2 lost
                frame = MocapFrame(seq, 0.0, 0.0, (float(k), 0.0, -1.0), (1.0, 0.0, 0.0, 0.0), True)
                sender.sendto(pack_mocap_datagram(frame, t, name), ("127.0.0.1", port))
            sender.sendto(pack_mocap_datagram(frame, t, "quad9"), ("127.0.0.1", port))  # not ours
            await asyncio.sleep(0.01)
        got = {name: await collect(view, 3) for name, view in views.items()}
    finally:
        sender.close()
        for view in views.values():
            view.close()
    assert all(p.position_ned_m[0] == 1.0 for p in got["quad1"])
    assert all(p.position_ned_m[0] == 2.0 for p in got["quad2"])
    assert adapter.stats.dropped == 2 and adapter.stats.other_bodies == 50
    assert views["quad1"].stats.frames == 50 and views["quad2"].stats.frames == 48
    # latency = the kernel's arrival stamp − the capture time: the 3 ms, not the test's sleeps
    assert views["quad1"].stats.latency_s == pytest.approx(0.003, abs=0.002)
    for pose in got["quad1"]:
        assert pose.received_s - pose.t_s == pytest.approx(0.003, abs=0.002)
