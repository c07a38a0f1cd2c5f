"""sim_bridge.hil as PX4 SITL's simulator, against a fake PX4: a pymavlink TCP client that connects
like simulator_mavlink does, reads HIL_SENSOR and answers with HIL_ACTUATOR_CONTROLS. The clock
is the wall clock, as with PX4 (each test runs a second or two)."""

from __future__ import annotations

import asyncio
import math
import os
import socket
import struct
import time

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from groundstation import rxtime  # noqa: E402
from sim_bridge.dynamics import GRAVITY_M_S2, hover_signal  # noqa: E402
from sim_bridge.hil import HIL_SENSOR_BARO, HIL_SENSOR_MAG, HilSimulator  # noqa: E402
from sim_bridge.mocap import MOCAP_HEADER  # noqa: E402
from sim_bridge.params import load_config, override  # noqa: E402
from sim_bridge.sensors import isa_pressure_hpa  # noqa: E402
from sim_bridge.truthlog import LOG_COLUMNS  # noqa: E402

mavlink = mavutil.mavlink
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
STEP_US = 4000  # [hil] imu_rate_hz 250


class FakePx4:
    """What PX4's simulator_mavlink does on the wire: connect, ask for HIL_STATE_QUATERNION, send a
    HEARTBEAT; then every received frame is queued with its arrival time (time.monotonic)."""

    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self.received: asyncio.Queue = asyncio.Queue()
        self._reader_task: asyncio.Task | None = None

    async def connect(self, port: int) -> None:
        reader, self.writer = await asyncio.open_connection("127.0.0.1", port)
        self._reader_task = asyncio.create_task(self._read(reader))
        self.send(self.mav.command_long_encode(0, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                               mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 5000, 0, 0, 0, 0, 0))
        self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0))

    async def _read(self, reader) -> None:
        while data := await reader.read(65536):
            now = time.monotonic()
            for msg in self._parser.parse_buffer(data) or []:
                self.received.put_nowait((now, msg))

    def send(self, msg) -> None:
        self.writer.write(msg.pack(self.mav))

    def reply(self, sensor, controls=(0.0,) * 4, armed: bool = True) -> None:
        """PX4's answer to one step: its outputs at the HIL_SENSOR's time, lockstep flag set."""
        self.send(self.mav.hil_actuator_controls_encode(sensor.time_usec, list(controls) + [0.0] * (16 - len(controls)),
                                                        ARMED if armed else mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 1))

    async def next(self, kind: str = "HIL_SENSOR", timeout_s: float = 1.0):
        """(arrival time, message) of the next frame of this kind."""
        deadline = time.monotonic() + timeout_s
        while True:
            arrival, msg = await asyncio.wait_for(self.received.get(), max(deadline - time.monotonic(), 0.0))
            if msg.get_type() == kind:
                return arrival, msg

    def newest(self, kind: str = "HIL_SENSOR"):
        """(arrival time, message) of the last frame of this kind already received, the queue emptied."""
        last = None
        while not self.received.empty():
            arrival, msg = self.received.get_nowait()
            if msg.get_type() == kind:
                last = (arrival, msg)
        return last

    async def close(self) -> None:
        self.writer.close()
        if self._reader_task is not None:
            self._reader_task.cancel()


async def hil_and_px4(config, **kwargs) -> tuple[HilSimulator, FakePx4]:
    hil = HilSimulator(config, port=0, **kwargs)
    await hil.start()
    px4 = FakePx4()
    await px4.connect(hil.port)
    await asyncio.wait_for(hil.connected.wait(), 1.0)
    return hil, px4


@pytest.fixture
def iris():
    return load_config(airframe="iris")


async def test_hil_sensor_at_the_imu_rate_on_the_wall_clock_with_the_resting_vehicles_sensors(iris) -> None:
    hil, px4 = await hil_and_px4(iris)
    try:
        await asyncio.sleep(1.0)  # PX4 booting: no replies yet, the clock runs at wall pace
        sensors, states = [], []
        while not px4.received.empty():
            arrival, msg = px4.received.get_nowait()
            if msg.get_type() == "HIL_SENSOR":
                sensors.append((arrival, msg))
            else:
                states.append(msg)
    finally:
        await px4.close()
        await hil.stop()
    times_us = np.array([m.time_usec for _, m in sensors])
    arrivals = np.array([a for a, _ in sensors])
    assert times_us[0] == STEP_US and np.all(np.diff(times_us) == STEP_US)  # PX4's clock: 4 ms steps from 4 ms
    # on the wall clock: step k leaves at mono0 + k * 4 ms, never early, within a few ms
    lateness_s = arrivals - (hil.mono0_s + times_us * 1e-6)
    assert lateness_s.min() > -0.0005 and np.median(lateness_s) < 0.004  # this loop, shared with the fake PX4, is late 1-2.5 ms under load
    assert len(sensors) == pytest.approx(250, rel=0.1)
    msgs = [m for _, m in sensors]
    accel = np.array([(m.xacc, m.yacc, m.zacc) for m in msgs])
    gyro = np.array([(m.xgyro, m.ygyro, m.zgyro) for m in msgs])
    # resting level on the floor, body FRD: the accelerometer reads -g along z (plus its bias), in m/s^2
    assert accel.mean(axis=0) == pytest.approx(np.array(iris.imu.accel_bias_m_s2) + (0.0, 0.0, -GRAVITY_M_S2), abs=0.02)
    assert gyro.mean(axis=0) == pytest.approx(iris.imu.gyro_bias_rad_s, abs=0.002)  # rad/s
    assert accel.std(axis=0) == pytest.approx([iris.imu.accel_noise_m_s2_per_sqrt_hz / math.sqrt(0.004)] * 3, rel=0.2)
    fields = np.array([m.fields_updated for m in msgs])
    assert np.all(fields & 0b111111 == 0b111111)  # accelerometer and gyro in every one
    assert fields[0] == 0b1101111111111  # the first carries everything: PX4 starts all its sensors at once
    with_mag = (fields & HIL_SENSOR_MAG) == HIL_SENSOR_MAG
    with_baro = (fields & HIL_SENSOR_BARO) == HIL_SENSOR_BARO
    assert with_mag.mean() == pytest.approx(100 / 250, abs=0.02) and with_baro.mean() == pytest.approx(50 / 250, abs=0.02)
    assert np.all(fields[~with_baro] & HIL_SENSOR_BARO == 0)  # the baro's three bits together or none
    mag = np.array([(m.xmag, m.ymag, m.zmag) for m in np.array(msgs)[with_mag]])
    assert mag.mean(axis=0) == pytest.approx(iris.mag.field_ned_gauss, abs=0.002)  # gauss, nose north
    baro = np.array([(m.abs_pressure, m.pressure_alt, m.temperature) for m in np.array(msgs)[with_baro]])
    ground = iris.baro.ground_altitude_amsl_m
    assert baro[:, 0].mean() == pytest.approx(isa_pressure_hpa(ground), abs=0.02)  # hPa
    assert baro[:, 1].mean() == pytest.approx(ground, abs=0.3)  # m AMSL
    assert baro[:, 2].mean() == pytest.approx(15.0 - 0.0065 * ground, abs=0.01)  # degC
    # the ground truth PX4 asked for (HIL_STATE_QUATERNION at 5000 us), level at SIH's home
    assert not any(m.get_type() == "HIL_GPS" for m in states)  # off by default: a mocap lab has no GNSS
    truths = [m for m in states if m.get_type() == "HIL_STATE_QUATERNION"]
    assert len(truths) == pytest.approx(len(sensors) * 200 / 250, rel=0.1)
    assert truths[-1].attitude_quaternion == pytest.approx([1.0, 0.0, 0.0, 0.0], abs=1e-6)
    assert (truths[-1].lat, truths[-1].lon, truths[-1].alt) == (473977420, 85455940, round(ground * 1e3))


async def test_once_px4_answers_the_simulation_advances_only_in_lockstep_with_it(iris) -> None:
    config = override(iris, "hil", "lockstep_timeout_s", 5.0)
    hil, px4 = await hil_and_px4(config)
    hover = hover_signal(config.vehicle)
    try:
        _, sensor = await px4.next()
        for _ in range(100):
            px4.reply(sensor, [hover] * 4)
            _, following = await px4.next()
            assert following.time_usec == sensor.time_usec + STEP_US  # one step per reply, none skipped
            sensor = following
        # until PX4's first answer the steps are not waited for: the boot's, and on a loaded machine
        # the one or two more sent while this process waited for the CPU (their answers come late)
        boot_extra = hil.stats["late_replies"]
        assert boot_extra <= 3 and hil.stats["replies"] + boot_extra == 99 and hil.stats["sensors_sent"] == 101
        # PX4 stops answering: nothing moves, however long the wall clock runs on
        t_s = hil.t_s
        with pytest.raises(TimeoutError):
            await px4.next(timeout_s=0.3)
        assert hil.t_s == t_s and hil.stats["sensors_sent"] == 101
        assert hil.sim.armed and hil.sim.quad.motor_commands == pytest.approx([hover] * 4)  # its outputs fly
        px4.reply(sensor, [hover] * 4)
        _, resumed = await px4.next()
        assert resumed.time_usec == sensor.time_usec + STEP_US
        assert hil.stats["lockstep_timeouts"] == 0
        # PX4 shutting down: the clock steps on without waiting, catching up with the wall clock it
        # fell behind while PX4 was silent (t_mono = mono0 + t_sim holds throughout), then at its pace
        hil.release_lockstep()
        start = time.monotonic()
        while time.monotonic() - start < 0.4:
            arrival, last = await px4.next()
            if arrival - start > 0.1:  # caught up: sent at its instant on the wall clock, never early
                assert 0.0 <= arrival - (hil.mono0_s + last.time_usec * 1e-6) < 0.015
        assert hil.stats["lockstep_timeouts"] == 0
    finally:
        await px4.close()
        await hil.stop()


async def test_a_px4_that_falls_behind_is_waited_for_at_most_the_timeout_then_not_until_it_caught_up(iris) -> None:
    timeout_s = 0.05
    hil, px4 = await hil_and_px4(override(iris, "hil", "lockstep_timeout_s", timeout_s))
    try:
        _, first = await px4.next()
        px4.reply(first)
        # the first step sent after that answer is awaited, and not answered: PX4 did not get the CPU
        # (steps the boot sent before the answer, one or two more on a loaded machine, were not awaited)
        await asyncio.sleep(0.02)
        t0, silent = px4.newest() or await px4.next()
        received = []
        while time.monotonic() - t0 < 0.3:
            received.append(await px4.next())
        arrivals = np.array([a for a, _ in received])
        times_us = np.array([m.time_usec for _, m in received])
        assert arrivals[0] - t0 == pytest.approx(timeout_s, abs=0.015)  # waited once, for the timeout
        assert np.all(np.diff(times_us) == STEP_US)  # PX4 still gets every step, in order
        # then the physics went on at wall pace without PX4 (after catching up the timeout's worth)
        assert 0.0 <= arrivals[-1] - (hil.mono0_s + times_us[-1] * 1e-6) < 0.015
        # at the step's pace, never again the timeout's wait (50 ms); under the suite's load this
        # process is now and then scheduled 10-20 ms late (18 ms seen), which is not a wait for PX4
        assert np.diff(arrivals[arrivals > arrivals[0] + 0.03]).max() < 0.035
        assert hil.stats["lockstep_timeouts"] == 1 and hil.stats["steps_ahead_of_px4"] >= len(received) - 1
        # PX4 catches up, answering every step it was sent (late), and then promptly for a while
        for msg in [silent] + [m for _, m in received]:
            px4.reply(msg)
        until = time.monotonic() + 0.05
        while time.monotonic() < until:
            _, msg = await px4.next()
            px4.reply(msg)
        # lockstep again: the next step unanswered is waited for, the timeout long
        arrival_a, _ = await px4.next()
        arrival_b, _ = await px4.next()
        assert arrival_b - arrival_a == pytest.approx(timeout_s, abs=0.015)
        assert hil.stats["lockstep_timeouts"] == 2 and hil.stats["late_replies"] >= len(received)
    finally:
        await px4.close()
        await hil.stop()


async def test_the_mocap_stream_and_the_truth_log_are_on_the_clock_px4_steps(iris, tmp_path, mocap_socket) -> None:
    config = override(iris, "mocap", "address", f"127.0.0.1:{mocap_socket.getsockname()[1]}")
    mocap_socket.setblocking(False)
    truth = tmp_path / "truth.csv"
    status = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    status.bind(("127.0.0.1", 0))
    status_port = status.getsockname()[1]
    status.close()
    hil, px4 = await hil_and_px4(config, truth_log_path=truth, status_port=status_port)
    hover = hover_signal(config.vehicle)
    frames = []
    loop = asyncio.get_running_loop()
    stamped = rxtime.enable(mocap_socket)

    def receive() -> None:  # arrival: the kernel's receive time, not when this busy loop read it
        data, ancillary, _, _ = mocap_socket.recvmsg(256, rxtime.ANCILLARY_BYTES)
        now_mono, now_unix = time.monotonic(), time.time()
        arrival_unix = rxtime.arrival_unix_s(ancillary, now_unix)
        frames.append((now_mono - (now_unix - arrival_unix), arrival_unix, data))

    loop.add_reader(mocap_socket.fileno(), receive)
    px4_status = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        _, sensor = await px4.next()
        for k in range(250):  # 1 s in lockstep, climbing on slightly more than the hover signal
            px4.reply(sensor, [hover + 0.05] * 4)
            _, sensor = await px4.next()
            if k == 100:  # PX4's status link: OFFBOARD, in the air
                for msg in (px4.mav.current_mode_encode(0, 0x00060000, 0x00060000),
                            px4.mav.extended_sys_state_encode(0, mavlink.MAV_LANDED_STATE_IN_AIR)):
                    px4_status.sendto(msg.pack(px4.mav), ("127.0.0.1", status_port))
    finally:
        loop.remove_reader(mocap_socket.fileno())
        px4_status.close()
        await px4.close()
        await hil.stop()
    rows = np.genfromtxt(truth, delimiter=",", names=True)
    assert list(rows.dtype.names) == list(LOG_COLUMNS)
    assert np.allclose(rows["t_mono_s"] - rows["t_sim_s"], hil.mono0_s, atol=2e-6)  # t_mono = mono0 + t_sim
    assert rows["z_m"][-1] < -0.05 and np.all(rows["armed"][rows["t_sim_s"] > 0.02] == 1)
    assert rows["esc0"][-1] == pytest.approx(hover + 0.05)
    assert rows["custom_mode"][-1] == 0x00060000 and rows["landed_state"][-1] == mavlink.MAV_LANDED_STATE_IN_AIR
    assert len(frames) == pytest.approx(100, abs=3)  # 100 Hz of simulated time
    delays_s = []
    for arrival, arrival_unix, data in frames:
        *_, capture_unix_s, x, y, z, qw, qx, qy, qz = MOCAP_HEADER.unpack_from(data)
        capture_sim_s = capture_unix_s + (arrival - arrival_unix) - hil.mono0_s  # the UNIX clock at arrival
        delays_s.append(arrival - (hil.mono0_s + capture_sim_s))
        row = np.argmin(np.abs(rows["t_sim_s"] - capture_sim_s))
        if abs(rows["t_sim_s"][row] - capture_sim_s) < 1e-6:  # a truth row at the same instant: the same pose
            assert z == pytest.approx(rows["z_m"][row], abs=0.003)
    # sent at capture + latency on the wall clock, though the physics steps up to 4 ms ahead of it:
    # never early, and late only by this process's timer delay, its event loop shared with the fake
    # PX4 (1-2 ms; 2.5 ms in the median beside the suite's fleet flights, CI run of 50ac875)
    assert stamped
    assert min(delays_s) > config.mocap.latency_s - 0.0005
    assert np.median(delays_s) < config.mocap.latency_s + 0.004  # < 2 x latency: a doubled one fails


async def test_the_hand_port_pushes_on_the_simulated_clock(iris) -> None:
    hil, px4 = await hil_and_px4(iris, hand_address="127.0.0.1:0")
    hand = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        _, sensor = await px4.next()
        px4.reply(sensor, armed=False)
        _, sensor = await px4.next()
        hand.sendto(struct.pack("<3d", 0.0, 1.5, 0.0), hil.hand_address)
        hand.sendto(b"not a force", hil.hand_address)
        for _ in range(10):
            px4.reply(sensor, armed=False)
            _, sensor = await px4.next()
        assert hil.sim.force_ext_ned_n == pytest.approx([0.0, 1.5, 0.0])
        pushed_at_s = hil.t_s
        while hil.t_s < pushed_at_s + 0.25:  # HAND_HOLD_S 0.2 of simulated time, then it lets go
            px4.reply(sensor, armed=False)
            _, sensor = await px4.next()
        assert hil.sim.force_ext_ned_n == pytest.approx([0.0, 0.0, 0.0])
        assert (hil.stats["hand_datagrams"], hil.stats["hand_bad_packets"]) == (1, 1)
    finally:
        hand.close()
        await px4.close()
        await hil.stop()


async def test_hil_gps_when_asked_for_gives_the_true_position_around_home(iris) -> None:
    config = override(iris, "hil", "gps_rate_hz", 10.0)
    hil, px4 = await hil_and_px4(config)
    try:
        await asyncio.sleep(0.5)
        fixes = []
        while not px4.received.empty():
            _, msg = px4.received.get_nowait()
            if msg.get_type() == "HIL_GPS":
                fixes.append(msg)
    finally:
        await px4.close()
        await hil.stop()
    assert len(fixes) == pytest.approx(5, abs=1)  # 10 Hz
    fix = fixes[-1]
    assert (fix.fix_type, fix.lat, fix.lon) == (3, 473977420, 85455940)  # a 3D fix at SIH's home, resting
    assert fix.alt == round(config.baro.ground_altitude_amsl_m * 1e3) and (fix.vn, fix.ve, fix.vd) == (0, 0, 0)
    assert fix.cog == 65535 and fix.eph == 30  # no course when still; 0.3 m horizontal accuracy
