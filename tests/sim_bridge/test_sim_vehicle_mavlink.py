"""The vehicle over real MAVLink 2 / UDP on 127.0.0.1, in real time, against a pymavlink client."""

from __future__ import annotations

import asyncio
import math
import struct
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink
from sim_mav_client import GCS_COMPID, GCS_SYSID, MavClient

from sim_bridge.autopilot import KILL_MAGIC
from sim_bridge.flight_controller import true_hover_thrust_norm
from sim_bridge.vehicle import SimVehicle

OFFBOARD = 0x00060000
AUTO_LOITER = 0x03040000
AUTO_LAND = 0x06040000
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


async def go_offboard_and_arm(client: MavClient, vehicle: SimVehicle) -> None:
    """Stream 50 Hz setpoints (bias-compensated rates, idle thrust) for 1.2 s, then OFFBOARD and arm."""
    client.rates_frd_rad_s = vehicle.config.imu.gyro_bias_rad_s
    client.thrust_norm = 0.0
    client.start_stream(50.0)
    await asyncio.sleep(1.2)
    ack = await client.command(mavlink.MAV_CMD_DO_SET_MODE, CUSTOM, 6)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    ack = await client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    hb = await client.recv("HEARTBEAT", 2.0, where=lambda m: m.base_mode & ARMED)
    assert hb.custom_mode == OFFBOARD and hb.system_status == mavlink.MAV_STATE_ACTIVE


async def test_heartbeat_says_px4_quadrotor_in_hold_over_mavlink_2(vehicle: SimVehicle, client: MavClient) -> None:
    hb = await client.recv("HEARTBEAT", 2.0)
    assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)  # 2, 12
    assert hb.custom_mode == AUTO_LOITER
    assert hb.base_mode == CUSTOM and hb.system_status == mavlink.MAV_STATE_STANDBY
    assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2 magic
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)


async def test_telemetry_streams_at_their_configured_rates(vehicle: SimVehicle, client: MavClient) -> None:
    client.drain()
    streams = ["ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "EXTENDED_SYS_STATE", "SYS_STATUS"]
    messages = await client.collect(streams, 2.0)
    counts = {}
    for m in messages:
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    assert counts["ATTITUDE"] == pytest.approx(100, abs=8)
    assert counts["ATTITUDE_QUATERNION"] == pytest.approx(100, abs=8)
    assert counts["LOCAL_POSITION_NED"] == pytest.approx(60, abs=5)
    assert counts["EXTENDED_SYS_STATE"] == pytest.approx(10, abs=2)
    assert counts["SYS_STATUS"] == pytest.approx(10, abs=2)
    ess = next(m for m in messages if m.get_type() == "EXTENDED_SYS_STATE")
    assert ess.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    q = next(m for m in messages if m.get_type() == "ATTITUDE_QUATERNION")
    assert (q.q1, q.q2, q.q3, q.q4) == pytest.approx((1.0, 0.0, 0.0, 0.0), abs=1e-9)  # w, x, y, z


async def test_set_message_interval_changes_a_stream(vehicle: SimVehicle, client: MavClient) -> None:
    ack = await client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 100_000)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    await asyncio.sleep(0.2)
    client.drain()
    assert len(await client.collect("ATTITUDE", 1.0)) == pytest.approx(10, abs=2)
    ack = await client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, -1)
    await asyncio.sleep(0.1)
    client.drain()
    assert await client.collect("ATTITUDE", 0.5) == []
    ack = await client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, 100_000)
    assert ack.result == mavlink.MAV_RESULT_DENIED  # no GPS on this vehicle


async def test_offboard_refused_without_stream_then_arm_climb_failsafe_land_disarm(
    vehicle: SimVehicle, client: MavClient
) -> None:
    ack = await client.command(mavlink.MAV_CMD_DO_SET_MODE, CUSTOM, 6)
    assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    await go_offboard_and_arm(client, vehicle)

    client.thrust_norm = 0.65
    await asyncio.sleep(0.6)
    client.thrust_norm = 0.3  # brake the climb
    await asyncio.sleep(0.35)
    client.thrust_norm = true_hover_thrust_norm(vehicle.config)
    await asyncio.sleep(0.3)
    client.drain()
    pos = await client.recv("LOCAL_POSITION_NED", 1.0)
    assert pos.z < -0.4  # climbed (NED: up is negative z)
    ess = await client.recv("EXTENDED_SYS_STATE", 1.0)
    assert ess.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR

    await client.stop_stream()
    stop_s = time.monotonic()
    while vehicle.sim.autopilot.custom_mode == OFFBOARD:
        await asyncio.sleep(0.005)
        assert time.monotonic() - stop_s < 3.0
    loss_after_s = time.monotonic() - stop_s
    assert loss_after_s == pytest.approx(vehicle.config.px4.COM_OF_LOSS_T, abs=0.1)
    hb = await client.recv("HEARTBEAT", 1.5, where=lambda m: m.custom_mode == AUTO_LAND)
    assert hb.system_status == mavlink.MAV_STATE_CRITICAL and hb.base_mode & ARMED
    await client.recv("EXTENDED_SYS_STATE", 1.0, where=lambda m: m.landed_state == mavlink.MAV_LANDED_STATE_LANDING)

    await client.recv("EXTENDED_SYS_STATE", 8.0, where=lambda m: m.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND)
    landed_s = time.monotonic()
    assert vehicle.sim.quad.position_ned_m[2] == 0.0
    await client.recv("HEARTBEAT", 4.0, where=lambda m: not m.base_mode & ARMED)
    assert time.monotonic() - landed_s == pytest.approx(vehicle.config.px4.COM_DISARM_LAND, abs=1.1)  # 1 Hz heartbeat
    assert not vehicle.sim.autopilot.armed


async def test_roll_right_then_kill_disarms_in_the_air_and_it_falls(vehicle: SimVehicle, client: MavClient) -> None:
    await go_offboard_and_arm(client, vehicle)
    client.thrust_norm = 0.65
    await asyncio.sleep(0.6)
    assert vehicle.sim.quad.position_ned_m[2] < -0.3
    bx, by, bz = vehicle.config.imu.gyro_bias_rad_s
    client.rates_frd_rad_s = (bx + 0.4, by, bz)  # roll right (FRD: +p)
    await asyncio.sleep(0.4)
    client.rates_frd_rad_s = (bx, by, bz)
    await asyncio.sleep(0.1)
    client.drain()
    att = await client.recv("ATTITUDE", 1.0)
    quat = await client.recv("ATTITUDE_QUATERNION", 1.0)
    pos = await client.recv("LOCAL_POSITION_NED", 1.0)
    assert 0.08 < att.roll < 0.25 and abs(att.pitch) < 0.02
    assert quat.q2 == pytest.approx(math.sin(att.roll / 2.0), abs=0.02) and quat.q1 > 0.98  # (w, x, y, z)
    assert pos.vy > 0.0  # a right roll moves it east (NED +y)
    ack = await client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # not while flying
    ack = await client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, KILL_MAGIC)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    client.drain()
    hb = await client.recv("HEARTBEAT", 1.5)
    assert not hb.base_mode & ARMED
    await client.stop_stream()
    fall_start_s = time.monotonic()
    while not vehicle.sim.quad.on_ground:
        assert vehicle.sim.quad.position_ned_m[2] <= 0.0
        await asyncio.sleep(0.01)
        assert time.monotonic() - fall_start_s < 3.0
    assert vehicle.sim.quad.position_ned_m[2] == 0.0


async def test_autopilot_version_home_and_unknown_commands(vehicle: SimVehicle, client: MavClient) -> None:
    request = mavlink.MAV_CMD_REQUEST_MESSAGE
    client.mav.command_long_send(1, 1, request, 0, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    version = await client.recv("AUTOPILOT_VERSION", 1.0)
    ack = await client.recv("COMMAND_ACK", 1.0, where=lambda m: m.command == mavlink.MAV_CMD_REQUEST_MESSAGE)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert (ack.target_system, ack.target_component) == (GCS_SYSID, GCS_COMPID)
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert version.flight_sw_version >> 24 == 1
    ack = await client.command(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    client.mav.command_long_send(1, 1, request, 0, mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)
    home = await client.recv("HOME_POSITION", 1.0)
    assert (home.x, home.y, home.z) == (0.0, 0.0, 0.0)
    ack = await client.command(mavlink.MAV_CMD_DO_SET_SERVO, 1, 1500)
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    client.mav.command_int_send(1, 1, 0, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    ack = await client.recv("COMMAND_ACK", 1.0, where=lambda m: m.command == mavlink.MAV_CMD_NAV_LAND)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    await client.recv("HEARTBEAT", 1.5, where=lambda m: m.custom_mode == AUTO_LAND)


async def test_commands_for_another_system_get_no_ack(vehicle: SimVehicle, client: MavClient) -> None:
    client.target_system = 2
    with pytest.raises(AssertionError, match="no"):
        await client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout_s=0.5)
    assert vehicle.stats["foreign_sysid_packets"] >= 1 and not vehicle.sim.autopilot.armed


async def test_params_served_with_px4_names_and_bytewise_ints(vehicle: SimVehicle, client: MavClient) -> None:
    client.mav.param_request_read_send(1, 1, b"MPC_THR_HOVER", -1)
    p = await client.recv("PARAM_VALUE", 1.0, where=lambda m: m.param_id == "MPC_THR_HOVER")
    assert p.param_value == pytest.approx(0.5) and p.param_type == mavlink.MAV_PARAM_TYPE_REAL32
    client.mav.param_request_read_send(1, 1, b"COM_OBL_RC_ACT", -1)
    p = await client.recv("PARAM_VALUE", 1.0, where=lambda m: m.param_id == "COM_OBL_RC_ACT")
    assert p.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", p.param_value))[0] == 4  # bytes of the int, not 4.0

    hold = struct.unpack("<f", struct.pack("<i", 5))[0]
    client.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", hold, mavlink.MAV_PARAM_TYPE_INT32)
    p = await client.recv("PARAM_VALUE", 1.0, where=lambda m: m.param_id == "COM_OBL_RC_ACT")
    assert struct.unpack("<i", struct.pack("<f", p.param_value))[0] == 5
    assert vehicle.sim.autopilot.px4["COM_OBL_RC_ACT"] == 5
    client.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 99.0, mavlink.MAV_PARAM_TYPE_REAL32)  # out of range
    text = await client.recv("STATUSTEXT", 1.0)
    assert "COM_OF_LOSS_T" in text.text
    p = await client.recv("PARAM_VALUE", 1.0, where=lambda m: m.param_id == "COM_OF_LOSS_T")
    assert p.param_value == pytest.approx(1.0)

    client.drain()
    client.mav.param_request_list_send(1, 1)
    values = await client.collect("PARAM_VALUE", 0.5)
    assert sorted(v.param_index for v in values) == list(range(values[0].param_count))
    assert {"MPC_THR_HOVER", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_DISARM_LAND"} <= {v.param_id for v in values}


async def test_ping_odometry_and_foreign_setpoints(vehicle: SimVehicle, client: MavClient) -> None:
    client.mav.ping_send(123456, 7, 0, 0)
    pong = await client.recv("PING", 1.0)
    assert (pong.time_usec, pong.seq, pong.target_system, pong.target_component) == (123456, 7, GCS_SYSID, GCS_COMPID)
    client.mav.timesync_send(0, 987654321)
    sync = await client.recv("TIMESYNC", 1.0, where=lambda m: m.tc1 != 0)
    assert sync.ts1 == 987654321 and sync.tc1 == pytest.approx(vehicle.sim.t_s * 1e9, abs=0.2e9)

    nan = float("nan")
    client.mav.odometry_send(
        1, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, 0.1, 0.2, -0.3, [1, 0, 0, 0],
        nan, nan, nan, nan, nan, nan, [nan] * 21, [nan] * 21, 0, mavlink.MAV_ESTIMATOR_TYPE_VISION, 100,
    )  # fmt: skip
    client.send_setpoint(0.9, (0.0, 0.0, 0.0), target_system=42)
    client.send_setpoint(0.1, (0.0, 0.0, 0.0), target_system=0)  # broadcast: obeyed
    await asyncio.sleep(0.2)
    assert vehicle.stats["odometry_received"] == 1
    assert vehicle.external_vision.position_ned_m == pytest.approx((0.1, 0.2, -0.3))
    assert vehicle.stats["foreign_sysid_packets"] == 1
    assert vehicle.stats["setpoints_received"] == 1


async def test_malformed_datagrams_are_counted_not_fatal(vehicle: SimVehicle, client: MavClient) -> None:
    address = ("127.0.0.1", vehicle.local_address[1])
    hb = bytearray(client.mav.heartbeat_encode(6, 8, 0, 0, 0).pack(client.mav))
    hb[-1] ^= 0xFF  # a broken checksum
    for junk in (b"\xfd\x09garbage that is not mavlink", bytes(hb), bytes(range(256)) * 3, b"\xfe"):
        client.conn.port.sendto(junk, address)
    await asyncio.sleep(0.2)
    assert vehicle.stats["bad_packets"] >= 2
    client.mav.ping_send(1, 1, 0, 0)
    assert (await client.recv("PING", 1.0)).time_usec == 1  # still alive and answering


async def test_highres_imu_streams_the_raw_imu_on_the_boot_clock_and_its_rate_can_be_raised(
    vehicle: SimVehicle, client: MavClient
) -> None:
    client.drain()
    messages = await client.collect("HIGHRES_IMU", 2.0)
    assert len(messages) == pytest.approx(100, abs=8)  # [telemetry] highres_imu_hz = 50
    imu = vehicle.config.imu
    acc = [(m.xacc, m.yacc, m.zacc) for m in messages]
    gyro = [(m.xgyro, m.ygyro, m.zgyro) for m in messages]
    # resting disarmed on the floor: -g along body z plus the biases (no EKF removes them)
    assert [sum(a[i] for a in acc) / len(acc) for i in range(3)] == pytest.approx(
        [imu.accel_bias_m_s2[0], imu.accel_bias_m_s2[1], imu.accel_bias_m_s2[2] - 9.80665], abs=0.02
    )
    assert [sum(g[i] for g in gyro) / len(gyro) for i in range(3)] == pytest.approx(imu.gyro_bias_rad_s, abs=0.002)
    assert {m.fields_updated for m in messages} == {0x3F}  # accelerometer and gyro, no magnetometer or baro yet
    times = [m.time_usec for m in messages]
    assert times == sorted(times) and times[-1] * 1e-6 == pytest.approx(vehicle.sim.t_s, abs=0.2)
    ack = await client.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, 5000)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    await asyncio.sleep(0.2)
    client.drain()
    assert len(await client.collect("HIGHRES_IMU", 1.0)) == pytest.approx(200, abs=20)


async def test_the_airframes_firmware_parameters_are_served_and_a_gain_set_takes_effect(
    vehicle: SimVehicle, client: MavClient
) -> None:
    expected = {"THR_MDL_FAC": 0.0, "CA_ROTOR0_PY": 0.159, "CA_ROTOR2_KM": -0.05, "MC_ROLLRATE_P": 0.15, "MC_YAWRATE_I": 0.1}
    for name, value in expected.items():
        client.mav.param_request_read_send(1, 1, name.encode(), -1)
        p = await client.recv("PARAM_VALUE", 1.0, where=lambda m, name=name: m.param_id == name)
        assert p.param_value == pytest.approx(value) and p.param_type == mavlink.MAV_PARAM_TYPE_REAL32
    client.mav.param_request_read_send(1, 1, b"IMU_GYRO_RATEMAX", -1)
    p = await client.recv("PARAM_VALUE", 1.0, where=lambda m: m.param_id == "IMU_GYRO_RATEMAX")
    assert p.param_type == mavlink.MAV_PARAM_TYPE_INT32 and struct.unpack("<i", struct.pack("<f", p.param_value))[0] == 400
    assert p.param_count == 41
    client.mav.param_set_send(1, 1, b"MC_ROLLRATE_P", 0.12, mavlink.MAV_PARAM_TYPE_REAL32)
    p = await client.recv("PARAM_VALUE", 1.0, where=lambda m: m.param_id == "MC_ROLLRATE_P")
    assert p.param_value == pytest.approx(0.12)
    assert vehicle.sim.vehicle.controller.rate_control._p[0] == pytest.approx(0.12)
    client.mav.param_set_send(1, 1, b"CA_ROTOR3_KM", 0.05, mavlink.MAV_PARAM_TYPE_REAL32)
    client.mav.param_set_send(1, 1, b"CA_ROTOR2_KM", 0.05, mavlink.MAV_PARAM_TYPE_REAL32)  # all CCW: no yaw left
    text = await client.recv("STATUSTEXT", 1.0)
    assert "CA_ROTOR" in text.text
    p = await client.recv("PARAM_VALUE", 1.0, where=lambda m: m.param_id == "CA_ROTOR2_KM")
    assert p.param_value == pytest.approx(-0.05)  # refused: the value in force is echoed
