"""PX4 SITL's simulator: this physics behind PX4's `simulator_mavlink` (the jMAVSim / Gazebo Classic
protocol), so real PX4 firmware flies the airframe, the scenario's pushes and the hand, while the
mocap stream and the truth log come from the same physics on the same clock.

The protocol, as PX4 implements it (src/modules/simulation/simulator_mavlink/SimulatorMavlink.cpp):

- PX4 is the TCP client: it connects to 4560+N (its instance N) and retries until someone listens,
  so `HilSimulator.start()` listens before PX4 starts. On connect PX4 sends a COMMAND_LONG
  SET_MESSAGE_INTERVAL(HIL_STATE_QUATERNION, 5000 us) and a HEARTBEAT; its startup script blocks
  until the first HIL_SENSOR.
- HIL_SENSOR (id 0, the lockstep IMU) sets PX4's clock: `px4_clock_settime(time_usec)`. Units:
  accelerometer m/s^2 and gyro rad/s (body FRD), magnetometer gauss, abs_pressure hPa,
  pressure_alt m, temperature degC. `fields_updated`: accelerometer bits 0-2, gyro 3-5, mag 6-8,
  baro 9 | 11 | 12 (abs_pressure, pressure_alt, temperature: PX4 takes the baro only with all three).
- After each step's modules have run (px4_lockstep_wait_for_components) PX4 sends one
  HIL_ACTUATOR_CONTROLS: controls[0..15] its outputs (0 while disarmed), `mode` with
  MAV_MODE_FLAG_SAFETY_ARMED, `flags` bit 0 = lockstep, `time_usec` its clock (= the HIL_SENSOR's).
  None come before its first actuator output exists (boot).
- HIL_GPS and HIL_STATE_QUATERNION (ground truth, for PX4's own log) are optional.

Lockstep here: HIL_SENSOR every 1/[hil] imu_rate_hz of simulation time, each sent when the wall
clock reaches it (t_mono = mono0 + t_sim, mono0 = the moment PX4 connected), and after PX4's first
HIL_ACTUATOR_CONTROLS the next step waits for the reply to this one: the physics never runs ahead of
PX4's outputs. The world the ground station sees (mocap, hand, truth) is on the wall clock, so when
PX4 does not answer within [hil] lockstep_timeout_s, or the simulation has fallen that far behind
the wall clock (PX4 or this process did not get the CPU: stalls of 50-100 ms happen on a loaded
2-core machine), nothing waits for PX4 any longer: the physics steps on at wall pace (catching up
first) with PX4's last outputs, PX4 still getting every HIL_SENSOR (it answers each, late), until
it has answered the latest, and lockstep resumes. `release_lockstep()` (PX4 shutting down) keeps the clock
stepping at wall pace without waiting, so PX4 can finish and exit 0.

PX4's flight mode and landed state reach the truth log over a UDP link of PX4's own on
127.0.0.1:19410+N (`Px4StatusListener`; sim_bridge.px4_sitl starts it for a HIL airframe).
Frames: world NED, body FRD.
"""

from __future__ import annotations

import asyncio
import math
import socket
from pathlib import Path

from sim_bridge.dynamics import quat_wxyz_from_matrix
from sim_bridge.mocap import MocapFrame, pack_mocap_datagram, unix_time_at
from sim_bridge.params import SimConfig
from sim_bridge.scenario import Scenario
from sim_bridge.simulation import HilSimulation
from sim_bridge.truthlog import TruthLog
from sim_bridge.vehicle import HOME_LAT_DEG_E7, HOME_LON_DEG_E7, mavlink, read_hand_port

HIL_SENSOR_ACCEL = 0b111
HIL_SENSOR_GYRO = 0b111 << 3
HIL_SENSOR_MAG = 0b111 << 6
HIL_SENSOR_BARO = (1 << 9) | (1 << 11) | (1 << 12)
EARTH_RADIUS_M = 6371000.0  # PX4 lib/geo CONSTANTS_RADIUS_OF_EARTH
GPS_FIX_3D = 3
GPS_EPH_CM, GPS_EPV_CM, GPS_SATELLITES = 30, 40, 12  # what a good RTK-less fix reports
SIM_SYSID, SIM_COMPID = 1, 51  # the simulator's own identity on the TCP link (jMAVSim's system, a free component)
MAX_HAND_DATAGRAMS_PER_WAKEUP = 100
SLOW_REPLY_S = 0.01  # a reply this late is counted: PX4, or this process, did not get the CPU


def _lat_lon_alt(position_ned_m, ground_altitude_amsl_m: float) -> tuple[int, int, int]:
    """(lat 1e-7 deg, lon 1e-7 deg, alt mm AMSL) of a world NED position around SIH's home."""
    lat0 = math.radians(HOME_LAT_DEG_E7 * 1e-7)
    lat = HOME_LAT_DEG_E7 + round(math.degrees(position_ned_m[0] / EARTH_RADIUS_M) * 1e7)
    lon = HOME_LON_DEG_E7 + round(math.degrees(position_ned_m[1] / (EARTH_RADIUS_M * math.cos(lat0))) * 1e7)
    return lat, lon, round((ground_altitude_amsl_m - position_ned_m[2]) * 1e3)


class HilStepper:
    """The lockstep's content without I/O: the messages of the current instant, PX4's outputs in,
    one step of physics out. `mav` frames the messages (pymavlink's MAVLink, file None)."""

    def __init__(self, sim: HilSimulation, config: SimConfig, mav) -> None:
        self.sim = sim
        self.config = config
        self.mav = mav
        hil = config.hil
        self.step_s = 1.0 / hil.imu_rate_hz
        self.physics_steps = round(config.vehicle.physics_rate_hz / hil.imu_rate_hz)
        self._mag_period_s, self._baro_period_s = 1.0 / hil.mag_rate_hz, 1.0 / hil.baro_rate_hz
        self._gps_period_s = 1.0 / hil.gps_rate_hz if hil.gps_rate_hz > 0 else None
        self._state_period_s: float | None = None  # PX4 asks for HIL_STATE_QUATERNION on connect
        self._next = {"mag": 0.0, "baro": 0.0, "gps": 0.0, "state": 0.0}  # sim time each is next due
        self._mag = (0.0, 0.0, 0.0)
        self._baro = (0.0, 0.0, 0.0)

    @property
    def time_usec(self) -> int:
        return round(self.sim.t_s * 1e6)

    def set_state_interval(self, interval_us: float) -> None:
        """PX4's SET_MESSAGE_INTERVAL for HIL_STATE_QUATERNION (µs; ≤ 0: off)."""
        self._state_period_s = interval_us * 1e-6 if interval_us > 0 else None

    def _due(self, name: str, period_s: float | None) -> bool:
        if period_s is None or self.sim.t_s + 1e-9 < self._next[name]:
            return False
        self._next[name] = (math.floor(self.sim.t_s / period_s + 1e-9) + 1) * period_s
        return True

    def messages(self) -> bytes:
        """The frames of this instant: HIL_SENSOR, then HIL_GPS and HIL_STATE_QUATERNION when due."""
        sim, mav = self.sim, self.mav
        fields = HIL_SENSOR_ACCEL | HIL_SENSOR_GYRO
        if self._due("mag", self._mag_period_s):
            self._mag = sim.read_mag(self._mag_period_s)
            fields |= HIL_SENSOR_MAG
        if self._due("baro", self._baro_period_s):
            self._baro = sim.read_baro(self._baro_period_s)
            fields |= HIL_SENSOR_BARO
        gyro, accel = sim.read_imu(self.step_s)
        pressure_hpa, pressure_alt_m, temperature_degc = self._baro
        t_us = self.time_usec
        out = mav.hil_sensor_encode(t_us, *accel, *gyro, *self._mag, pressure_hpa, 0.0, pressure_alt_m,
                                    temperature_degc, fields, 0).pack(mav)
        if self._due("gps", self._gps_period_s):
            out += self._gps(t_us)
        if self._due("state", self._state_period_s):
            out += self._state(t_us)
        return out

    def _gps(self, t_us: int) -> bytes:
        """HIL_GPS of the true position and velocity (no noise: a fix as good as its eph says)."""
        quad = self.quad
        vn, ve, vd = quad._v
        lat, lon, alt = _lat_lon_alt(quad._p, self.config.baro.ground_altitude_amsl_m)
        speed = math.hypot(vn, ve)
        cog = round(math.degrees(math.atan2(ve, vn)) * 100) % 36000 if speed > 0.05 else 65535
        return self.mav.hil_gps_encode(t_us, GPS_FIX_3D, lat, lon, alt, GPS_EPH_CM, GPS_EPV_CM, round(speed * 100),
                                       round(vn * 100), round(ve * 100), round(vd * 100), cog, GPS_SATELLITES,
                                       0, 0).pack(self.mav)

    def _state(self, t_us: int) -> bytes:
        """HIL_STATE_QUATERNION, the truth PX4 logs as ground truth; its acceleration fields carry
        the world NED acceleration in mm/s^2, as PX4 reads them back (/1000 into m/s^2)."""
        quad = self.quad
        lat, lon, alt = _lat_lon_alt(quad._p, self.config.baro.ground_altitude_amsl_m)
        vx, vy, vz = (max(-32767, min(32767, round(v * 100))) for v in quad._v)
        ax, ay, az = (max(-32767, min(32767, round(a * 1000))) for a in quad._a)
        return self.mav.hil_state_quaternion_encode(t_us, quat_wxyz_from_matrix(quad._r), *quad._w, lat, lon, alt,
                                                    vx, vy, vz, 0, 0, ax, ay, az).pack(self.mav)

    @property
    def quad(self):
        return self.sim.quad

    def apply(self, controls, mode: int) -> None:
        """PX4's HIL_ACTUATOR_CONTROLS: its motor outputs, armed from `mode`."""
        self.sim.set_actuator_controls(controls, bool(mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED))

    def advance(self, hand_until_s: float | None = None) -> bool:
        """One lockstep step of physics; True if the hand's hold lapsed (its force set to zero) on the way."""
        sim, quad = self.sim, self.sim.quad
        target_steps = quad.steps + self.physics_steps
        lapsed = hand_until_s is not None and hand_until_s <= target_steps * quad.dt_s + 1e-9
        if lapsed:
            sim.advance_to(hand_until_s)
            sim.set_manual_force((0.0, 0.0, 0.0))
        step = sim.step
        while quad.steps < target_steps:
            step()
        return lapsed


class _Px4Connection(asyncio.Protocol):
    """The TCP link PX4 connected on: MAVLink 2 from PX4 parsed as a stream."""

    def __init__(self, owner: HilSimulator) -> None:
        self.owner = owner
        self.transport: asyncio.Transport | None = None
        self._mav = mavlink.MAVLink(None)
        self._mav.robust_parsing = True

    def connection_made(self, transport) -> None:
        self.transport = transport
        self.owner._on_connect(self)

    def data_received(self, data: bytes) -> None:
        try:
            msgs = self._mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some corrupt frames: counted, the stream goes on
            self.owner.stats["bad_packets"] += 1
            return
        for msg in msgs:
            self.owner._on_message(msg)

    def connection_lost(self, exc) -> None:
        self.owner._on_disconnect(self)


class Px4StatusListener(asyncio.DatagramProtocol):
    """PX4's flight mode (CURRENT_MODE, HEARTBEAT) and landed state (EXTENDED_SYS_STATE) from a UDP
    link PX4 sends to 127.0.0.1:`port`, copied into the HilSimulation for its truth rows."""

    def __init__(self, sim: HilSimulation, port: int) -> None:
        self.sim = sim
        self.port = port
        self.messages = 0
        self._current_mode_seen = False
        self._mav = mavlink.MAVLink(None)
        self._mav.robust_parsing = True
        self._transport = None

    async def start(self) -> None:
        self._transport, _ = await asyncio.get_running_loop().create_datagram_endpoint(
            lambda: self, local_addr=("127.0.0.1", self.port))

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    def datagram_received(self, data: bytes, addr) -> None:
        try:
            msgs = self._mav.parse_buffer(data) or []
        except Exception:
            return
        for msg in msgs:
            kind = msg.get_type()
            if kind == "CURRENT_MODE":
                self.sim.custom_mode = msg.custom_mode
                self._current_mode_seen = True
            elif kind == "HEARTBEAT" and msg.autopilot == mavlink.MAV_AUTOPILOT_PX4 and not self._current_mode_seen:
                self.sim.custom_mode = msg.custom_mode  # 1 Hz, until the 50 Hz CURRENT_MODE comes
            elif kind == "EXTENDED_SYS_STATE":
                self.sim.landed_state = msg.landed_state
            else:
                continue
            self.messages += 1


class HilSimulator:
    """This physics as PX4 SITL's simulator on TCP 127.0.0.1:`port`, with the mocap stream to
    `config.mocap.address`, the hand port, the truth log and PX4's status on `status_port`.

    `await start()` listens (before PX4 starts); PX4's connection starts the clock; `connected` is
    set then. `release_lockstep()` before stopping PX4; `await stop()` closes everything.
    `stats`: sensors_sent, replies (awaited ones, in lockstep), reply_wait_max_s, slow_replies
    (> SLOW_REPLY_S), lockstep_timeouts (PX4 or the simulation fell behind), steps_ahead_of_px4 (sent meanwhile without
    waiting), late_replies (the answers to those), behind_max_s (how far the simulation fell behind the
    wall clock), tick_late_max_s (this process's own timer delay), mocap_sent, mocap_send_errors,
    hand_datagrams, hand_bad_packets, bad_packets, refused_connections.
    """

    def __init__(self, config: SimConfig, scenario: Scenario | None = None, *, port: int,
                 truth_log_path: str | Path | None = None, hand_address: str | None = None,
                 status_port: int | None = None) -> None:
        self.config = config
        self.port = port
        self.sim = HilSimulation(config, scenario, mocap_sink=self._on_mocap_frame)
        self._mav = mavlink.MAVLink(None, srcSystem=SIM_SYSID, srcComponent=SIM_COMPID)
        self.stepper = HilStepper(self.sim, config, self._mav)
        self.stats: dict[str, float] = dict.fromkeys(
            ("sensors_sent", "replies", "reply_wait_max_s", "slow_replies", "lockstep_timeouts", "steps_ahead_of_px4",
             "late_replies", "behind_max_s", "tick_late_max_s",
             "mocap_sent", "mocap_send_errors", "hand_datagrams", "hand_bad_packets", "bad_packets",
             "refused_connections"), 0)
        self.connected = asyncio.Event()
        self.disconnected = asyncio.Event()
        self.mono0_s: float | None = None
        self._truth_log_path = truth_log_path
        self._truth_log: TruthLog | None = None
        self._hand_address = hand_address
        self._hand_sock: socket.socket | None = None
        self._hand_until_s: float | None = None
        self._status = Px4StatusListener(self.sim, status_port) if status_port is not None else None
        self._server: asyncio.Server | None = None
        self._px4: _Px4Connection | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._mocap_sock: socket.socket | None = None
        self._mocap_addr: tuple[str, int] | None = None
        self._lockstep = True
        self._replied = False  # PX4's first HIL_ACTUATOR_CONTROLS came: from then on each step waits for one
        self._awaiting_usec: int | None = None  # the step whose reply is awaited
        self._px4_behind = False  # a reply timed out: no waiting until PX4 has answered the latest step
        self._sent_usec = 0  # time_usec of the latest HIL_SENSOR
        self._sent_at_s = 0.0
        self._tick_handle: asyncio.TimerHandle | None = None
        self._tick_due_s = 0.0
        self._timeout_handle: asyncio.TimerHandle | None = None

    # ---- lifecycle ------------------------------------------------------------------------------
    async def start(self) -> None:
        """Listen for PX4 and open the hand port and PX4's status link (no clock runs yet)."""
        self._loop = asyncio.get_running_loop()
        host, _, port = self.config.mocap.address.rpartition(":")
        self._mocap_addr = (host, int(port))
        self._mocap_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._mocap_sock.setblocking(False)
        if self._hand_address is not None:
            host, _, port = self._hand_address.rpartition(":")
            self._hand_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._hand_sock.setblocking(False)
            self._hand_sock.bind((host or "127.0.0.1", int(port)))
            self._loop.add_reader(self._hand_sock.fileno(), self._on_hand_readable)
        if self._status is not None:
            await self._status.start()
        self._server = await self._loop.create_server(lambda: _Px4Connection(self), "127.0.0.1", self.port)
        self.port = self._server.sockets[0].getsockname()[1]  # the bound one, when 0 asked for a free port

    async def stop(self) -> None:
        for handle in (self._tick_handle, self._timeout_handle):
            if handle is not None:
                handle.cancel()
        self._tick_handle = self._timeout_handle = None
        if self._server is not None:
            self._server.close()
            self._server = None
        if self._px4 is not None and self._px4.transport is not None:
            self._px4.transport.close()
        if self._status is not None:
            self._status.close()
        if self._hand_sock is not None:
            self._loop.remove_reader(self._hand_sock.fileno())
            self._hand_sock.close()
            self._hand_sock = None
        if self._mocap_sock is not None:
            self._mocap_sock.close()
            self._mocap_sock = None
        if self._truth_log is not None:
            self._truth_log.close()
            self._truth_log = None
            self.sim.truth_sink = None

    @property
    def hand_address(self) -> tuple[str, int] | None:
        return self._hand_sock.getsockname() if self._hand_sock is not None else None

    def release_lockstep(self) -> None:
        """Step on at wall pace without waiting for PX4 (it is shutting down, or gone)."""
        self._lockstep = False
        if self._awaiting_usec is not None:
            self._timeout_handle.cancel()
            self._awaiting_usec = None
            self._advance()

    @property
    def t_s(self) -> float:
        return self.sim.t_s

    # ---- PX4's connection -----------------------------------------------------------------------
    def _on_connect(self, conn: _Px4Connection) -> None:
        if self._px4 is not None:  # one PX4 flies this physics
            self.stats["refused_connections"] += 1
            conn.transport.close()
            return
        self._px4 = conn
        self.mono0_s = self._loop.time()  # asyncio's clock is time.monotonic()
        if self._truth_log_path is not None:
            self._truth_log = TruthLog(self._truth_log_path, self.mono0_s)
            self.sim.truth_sink = self._truth_log.write
        self.connected.set()
        self._advance()  # PX4's clock starts one step in: 0 is "never" to its timestamps

    def _on_disconnect(self, conn: _Px4Connection) -> None:
        if conn is not self._px4:
            return
        for handle in (self._tick_handle, self._timeout_handle):
            if handle is not None:
                handle.cancel()
        self._awaiting_usec = None
        self.disconnected.set()

    def _on_message(self, msg) -> None:
        kind = msg.get_type()
        if kind == "HIL_ACTUATOR_CONTROLS":
            self._on_actuator_controls(msg)
        elif kind == "COMMAND_LONG" and msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL \
                and int(msg.param1) == mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
            self.stepper.set_state_interval(msg.param2)

    def _on_actuator_controls(self, msg) -> None:
        self.stepper.apply(msg.controls, msg.mode)  # its newest outputs, whichever step they answer
        if self._awaiting_usec is not None and msg.time_usec >= self._awaiting_usec:
            self.stats["replies"] += 1
            wait_s = self._loop.time() - self._sent_at_s
            if wait_s > self.stats["reply_wait_max_s"]:
                self.stats["reply_wait_max_s"] = wait_s
            if wait_s > SLOW_REPLY_S:
                self.stats["slow_replies"] += 1
            self._timeout_handle.cancel()
            self._awaiting_usec = None
            self._advance()
            return
        if self._replied:  # an answer to a step not waited for (PX4 behind, or shutting down)
            self.stats["late_replies"] += 1
        self._replied = True  # the first (at boot): from now on each step waits for its reply
        if self._px4_behind and msg.time_usec >= self._sent_usec:
            self._px4_behind = False  # caught up: the next step waits again

    # ---- the lockstep ---------------------------------------------------------------------------
    def _tick(self) -> None:
        """The wall clock reached the simulation's instant: PX4 gets its sensors."""
        self._tick_handle = None
        conn = self._px4
        if conn is None or conn.transport is None or conn.transport.is_closing():
            return
        now = self._loop.time()
        behind_s = now - (self.mono0_s + self.sim.t_s)
        if behind_s > self.stats["behind_max_s"]:
            self.stats["behind_max_s"] = behind_s
        late_s = now - self._tick_due_s  # this process's own scheduling delay
        if late_s > self.stats["tick_late_max_s"]:
            self.stats["tick_late_max_s"] = late_s
        conn.transport.write(self.stepper.messages())
        self._sent_usec = self.stepper.time_usec
        self.stats["sensors_sent"] += 1
        if behind_s > self.config.hil.lockstep_timeout_s and self._replied and not self._px4_behind:
            self._px4_behind = True  # this process, or PX4, lost the CPU: catch up with the wall clock first
            self.stats["lockstep_timeouts"] += 1
        if self._lockstep and self._replied and not self._px4_behind:
            self._awaiting_usec = self._sent_usec
            self._sent_at_s = now
            self._timeout_handle = self._loop.call_later(self.config.hil.lockstep_timeout_s, self._on_reply_timeout)
        else:
            if self._px4_behind:
                self.stats["steps_ahead_of_px4"] += 1
            self._advance()

    def _on_reply_timeout(self) -> None:
        """PX4 is late: the world goes on at wall pace without it until it has caught up."""
        self._awaiting_usec = None
        self._px4_behind = True
        self.stats["lockstep_timeouts"] += 1
        self._advance()

    def _advance(self) -> None:
        """One step of physics with PX4's last outputs, then wait for the wall clock to reach it."""
        if self.stepper.advance(self._hand_until_s):
            self._hand_until_s = None
        due_s = self.mono0_s + self.sim.t_s
        self._tick_due_s = max(due_s, self._loop.time())
        self._tick_handle = self._loop.call_at(due_s, self._tick)

    # ---- mocap ----------------------------------------------------------------------------------
    def _on_mocap_frame(self, frame: MocapFrame) -> None:
        """Captured while stepping (up to a step ahead of the wall clock): sent at its send time."""
        datagram = pack_mocap_datagram(frame, unix_time_at(self.mono0_s + frame.capture_t_s),
                                       self.config.mocap.body_name)
        self._loop.call_at(self.mono0_s + frame.send_t_s, self._send_mocap, datagram)

    def _send_mocap(self, datagram: bytes) -> None:
        if self._mocap_sock is None:
            return
        try:
            self._mocap_sock.sendto(datagram, self._mocap_addr)
            self.stats["mocap_sent"] += 1
        except OSError:
            self.stats["mocap_send_errors"] += 1  # nobody listening yet is normal for a mocap system

    # ---- the hand -------------------------------------------------------------------------------
    def _on_hand_readable(self) -> None:
        until = read_hand_port(self._hand_sock, self.stats, self.sim, MAX_HAND_DATAGRAMS_PER_WAKEUP)
        if until is not None:
            self._hand_until_s = until

    def summary(self) -> str:
        """One line of the lockstep's counters."""
        s = self.stats
        return (f"hil: {s['sensors_sent']} HIL_SENSOR, {s['replies']} replies in lockstep "
                f"(longest wait {s['reply_wait_max_s'] * 1e3:.1f} ms, {s['slow_replies']} over {SLOW_REPLY_S * 1e3:.0f} ms), "
                f"{s['lockstep_timeouts']} timeouts ({s['steps_ahead_of_px4']} steps ahead of PX4 until it caught up), "
                f"{s['late_replies']} late replies; behind the wall clock by at most "
                f"{s['behind_max_s'] * 1e3:.1f} ms (this process's own timers late by at most {s['tick_late_max_s'] * 1e3:.1f} ms); "
                f"{s['mocap_sent']} mocap frames; simulated {self.sim.t_s:.2f} s")
