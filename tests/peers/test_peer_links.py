"""Both vehicle links against the simulated vehicle (in this process, real UDP on loopback): the
ground station reads MPC_THR_HOVER from the vehicle at connect; the MAVSDK link's commands,
telemetry and external vision; `--mocap vehicle` raises the telemetry rates and is never echoed
back to the vehicle as ODOMETRY."""

import asyncio
import time

import numpy as np
import pytest
from peer_helpers import free_port

from groundstation import config
from groundstation.link.factory import open_link
from groundstation.link.mavlink import MavlinkLink
from groundstation.link.mavsdk_link import DirectMessage, MavsdkLink
from groundstation.mocap.sim import SimMocap
from groundstation.mocap.vehicle_telemetry import VehicleTelemetryMocap
from groundstation.runtime import Runtime
from groundstation.types import Command, LandedState, Pose
from sim_bridge.params import load_config, override
from sim_bridge.vehicle import SimVehicle

HOVER = 0.47  # not the ground station's config value (0.5): it must come from the vehicle


async def sim_vehicle(**px4) -> tuple[SimVehicle, int, int]:
    mav_port, mocap_port = free_port(), free_port()
    cfg = override(load_config(None), "mavlink", "url", f"udpout:127.0.0.1:{mav_port}")
    cfg = override(cfg, "mocap", "address", f"127.0.0.1:{mocap_port}")
    for name, value in px4.items():
        cfg = override(cfg, "px4", name, value)
    vehicle = SimVehicle(cfg)
    await vehicle.start()
    return vehicle, mav_port, mocap_port


async def test_mavsdk_link_commands_telemetry_and_vision():
    vehicle, mav_port, _ = await sim_vehicle()
    cfg = config.load()
    link = MavsdkLink(cfg, f"udpin:127.0.0.1:{mav_port}")
    seen: dict[str, DirectMessage] = {}
    link.on_message = lambda m: seen.setdefault(m.get_type(), m)
    stream_thrust = [0.0]

    async def stream():
        while True:
            link.send(Command(time.monotonic(), stream_thrust[0], np.zeros(3)))
            link.send_pose(Pose(time.monotonic(), np.array([0.1, 0.2, -0.3]), np.array([1.0, 0.0, 0.0, 0.0])))
            await asyncio.sleep(0.01)

    task = None
    try:
        await link.connect()
        st = link.status
        assert st.connected and not st.armed and st.flight_mode == "AUTO.LOITER" and st.system_status == 3
        assert await link.read_param("MPC_THR_HOVER") == pytest.approx(0.5)
        assert not await link.set_offboard()  # no setpoint stream yet: refused
        assert await link.command(511, 32, 10_000) == 0  # SET_MESSAGE_INTERVAL over MavlinkDirect
        assert await link.command(511, 9999, 10_000) == 2  # DENIED for a message it does not stream
        task = asyncio.create_task(stream())
        await asyncio.sleep(1.3)
        assert await link.set_offboard() and await link.arm()
        stream_thrust[0] = 0.62
        await asyncio.sleep(1.5)
        assert st.flight_mode == "OFFBOARD" and st.armed and st.landed_state == LandedState.IN_AIR
        assert link.position_velocity_ned.position.down_m < -0.3 and link.attitude_q is not None
        assert not await link.disarm()  # in the air: refused
        ev = vehicle.external_vision
        assert ev.estimator_type == 2 and ev.frame_id == 1  # VISION, LOCAL_NED: what EKF2 fuses
        np.testing.assert_allclose(ev.position_ned_m, [0.1, 0.2, -0.3], atol=1e-6)
        assert await link.disarm(force=True)  # kill: COMPONENT_ARM_DISARM p2 = 21196
        await asyncio.sleep(1.2)
        assert not st.armed
        assert not link.send(Command(0.0, float("nan"), np.zeros(3)))
        c = st.counters
        assert c["rejected_setpoints"] == 1 and c["setpoints_sent"] > 200 and c["odometry_sent"] > 200
        assert c["heartbeats"] >= 3 and c["acks"] >= 5 and c["foreign"] == 0
        assert seen["COMMAND_ACK"].target_system == cfg.link.gcs_sysid and seen["HEARTBEAT"].get_srcSystem() == 1
    finally:
        if task is not None:
            task.cancel()
        link.close()
        await vehicle.stop()


@pytest.mark.parametrize("kind", ["mavlink", "mavsdk"])
async def test_runtime_reads_hover_thrust_and_flies_on_vehicle_telemetry(kind):
    """At connect the runtime reads MPC_THR_HOVER from the vehicle (not its own config's 0.5), over
    either link; with `--mocap vehicle` the telemetry rates go up and nothing goes back as ODOMETRY."""
    vehicle, mav_port, mocap_port = await sim_vehicle(MPC_THR_HOVER=HOVER)
    cfg = config.load()
    assert cfg.vehicle.hover_thrust == 0.5
    mocap = VehicleTelemetryMocap("quad1", cfg.controller.rate_hz)
    rt = Runtime(cfg, open_link(cfg, kind, f"udpin:127.0.0.1:{mav_port}"), mocap)
    try:
        await rt.start()
        assert rt.loop.hover_thrust == pytest.approx(HOVER)
        assert rt.link.status.hover_thrust_param == pytest.approx(HOVER)
        await asyncio.sleep(2.5)  # the rate statistics span the last 200 frames
        assert mocap.rates_accepted == {31: True, 32: True}
        assert 80 < mocap.stats.rate_hz < 120, mocap.stats.as_dict()  # raised from the default 30 Hz
        # a starved simulator on a loaded machine can leave one position without a fresh attitude
        # (one tracking-lost event); more would mean the adapter pairs the two streams wrongly
        assert mocap.stats.latency_s < 0.02 and mocap.stats.tracking_lost <= 1
        assert rt.loop._est_t_s is not None  # poses reach the estimator
        assert vehicle.stats["odometry_received"] == 0  # never echoed back as external vision
    finally:
        await rt.close()
        await vehicle.stop()


async def test_a_mocap_system_is_forwarded_as_vision():
    """The counterpart: with a real mocap source the pose does go to the vehicle as ODOMETRY."""
    vehicle, mav_port, mocap_port = await sim_vehicle()
    cfg = config.load()
    rt = Runtime(cfg, open_link(cfg, "mavlink", f"udpin:127.0.0.1:{mav_port}"), SimMocap(f"127.0.0.1:{mocap_port}", "quad1"))
    try:
        await rt.start()
        await asyncio.sleep(0.5)
        assert vehicle.stats["odometry_received"] > 20
    finally:
        await rt.close()
        await vehicle.stop()


async def _linked_to_a_raw_peer():
    """A MavlinkLink connected to a bare pymavlink endpoint playing the vehicle (heartbeats at 20 Hz)."""
    from pymavlink import mavutil

    port = free_port()
    link = MavlinkLink(config.load(), f"udpin:127.0.0.1:{port}")
    peer = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)

    async def heartbeats():
        while True:
            peer.mav.heartbeat_send(2, 12, 0, 0, 3)
            await asyncio.sleep(0.05)

    beating = asyncio.create_task(heartbeats())
    await link.connect()
    return link, peer, beating


async def test_timesync_round_trips_are_timed_from_when_the_kernel_received_the_reply():
    """Replies that wait in the socket while the loop is busy (a tick, here 8 ms) still give their true
    round trip: the link times them from the kernel's receive time, not from when it read them."""
    link, peer, beating = await _linked_to_a_raw_peer()
    try:
        replies0, answered = link.clock.replies, 0
        deadline = time.monotonic() + 3.0
        while answered < 5 and time.monotonic() < deadline:
            msg = peer.recv_match(type="TIMESYNC", blocking=False)
            if msg is not None and msg.tc1 == 0:  # our request: answer at once, then keep the loop busy
                peer.mav.timesync_send(10**9 + time.monotonic_ns(), msg.ts1)
                time.sleep(0.008)
                answered += 1
            await asyncio.sleep(0.001)
        await asyncio.sleep(0.02)
        assert answered == 5 and link.clock.replies - replies0 >= 5
        rtts_ms = [sample[2] * 1e3 for sample in link.clock._samples][-5:]
        assert max(rtts_ms) < 6.0, rtts_ms  # timed from when they were read, each would be > 8 ms
    finally:
        beating.cancel()
        link.close()
        peer.close()


async def test_a_timesync_request_read_late_is_answered_with_the_middle_of_its_wait():
    """A vehicle's TIMESYNC request that waited in the socket (8 ms here, the loop busy): the answer's
    tc1 is the middle of that wait (kernel receive time to answer), so the vehicle, which places tc1
    at the middle of its round trip, is not misled by the wait."""
    link, peer, beating = await _linked_to_a_raw_peer()
    try:
        await asyncio.sleep(0.1)
        while peer.recv_match(blocking=False) is not None:  # what the link sent so far
            pass
        sent_ns = time.monotonic_ns()
        peer.mav.timesync_send(0, 123456789)
        sent_end_ns = time.monotonic_ns()
        time.sleep(0.008)  # the loop is busy: the request waits in the socket
        before_ns = time.monotonic_ns()
        reply = None
        deadline = time.monotonic() + 2.0
        while reply is None and time.monotonic() < deadline:
            await asyncio.sleep(0)  # a pass of the loop: the link reads and answers it
            after_ns = time.monotonic_ns()  # the answer, once here, was sent before this
            msg = peer.recv_match(type="TIMESYNC", blocking=False)
            if msg is not None and msg.tc1 != 0 and msg.ts1 == 123456789:
                reply = msg
        assert reply is not None
        assert (sent_ns + before_ns) // 2 <= reply.tc1 <= (sent_end_ns + after_ns) // 2
    finally:
        beating.cancel()
        link.close()
        peer.close()
