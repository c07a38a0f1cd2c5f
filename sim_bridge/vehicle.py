"""The simulated PX4 vehicle on the network: a MAVLink 2 endpoint (pymavlink, UDP) and the mocap stream.

Runs on asyncio: the pymavlink socket is registered with `loop.add_reader`, and a `Runner` drives
one or several vehicles (a fleet, sim_bridge.fleet) with one physics task that advances each
`Simulation` by wall-clock time in fixed steps, one telemetry scheduler that sends every vehicle's
streams at their rates, and one mocap clock: at each frame's send time (capture + latency) it brings
all vehicles up to the wall clock and sends the frames captured then, one datagram per body on one
shared socket, and one multi-body frame to the pose servers. Every input (a datagram, a command, the
hand) first advances its vehicle to the wall clock, so it acts at the right simulated instant. The
high-rate MAVLink traffic is framed by sim_bridge.mavfast when unsigned (pymavlink otherwise).
Malformed input is counted and dropped, never fatal. Simulation time 0 is the runner's start;
`t_mono = mono0 + t_sim` (a frame's UNIX capture time is read off the UNIX clock as it sends: mocap.unix_time_at).
"""

from __future__ import annotations

import asyncio
import logging
import math
import os
import socket
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# mavutil picks MAVLink 1 or 2 when it is imported, from this variable.
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # someone imported mavutil before us
    mavutil.set_dialect(mavutil.current_dialect)
mavlink = mavutil.mavlink

from sim_bridge.dynamics import quat_wxyz_from_matrix  # noqa: E402
from sim_bridge.mavfast import FastDecoder, FastEncoder  # noqa: E402
from sim_bridge.mocap import MocapFrame, pack_mocap_datagram, unix_time_at  # noqa: E402
from sim_bridge.params import SimConfig, SimConfigError, validate_value  # noqa: E402
from sim_bridge import signing  # noqa: E402
from sim_bridge.scenario import Scenario  # noqa: E402
from sim_bridge.simulation import Simulation  # noqa: E402
from sim_bridge.truthlog import TruthLog  # noqa: E402

log = logging.getLogger(__name__)

# The physics task is a backstop: the mocap clock, the telemetry scheduler and every input already
# bring the vehicles up to the wall clock before they act.
PHYSICS_TASK_PERIOD_S = 0.02
# The "hand" port: each datagram is one world-NED force `<3d` (N), held this long unless renewed,
# so a client that repeats it while a key is held pushes, and one that stops sending lets go.
HAND_DATAGRAM = struct.Struct("<3d")
HAND_HOLD_S = 0.2
HAND_MAX_FORCE_N = 50.0  # a larger |force| is not a hand: counted as bad and dropped
MAX_MESSAGES_PER_WAKEUP = 500
MAX_TELEMETRY_SLEEP_S = 0.05  # so a changed message interval takes effect quickly
# PX4 v1.16.0 release, encoded as PX4 does: major << 24 | minor << 16 | patch << 8 | type (255 = release).
FLIGHT_SW_VERSION = (1 << 24) | (16 << 16) | (0 << 8) | 255
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
)
# Home as in PX4 SIH (Zurich); the local origin (0, 0, 0) NED is home.
HOME_LAT_DEG_E7, HOME_LON_DEG_E7, HOME_ALT_MM = 473977420, 85455940, 488000
SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
)
STREAM_RATE_KEYS = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: "heartbeat_hz",
    mavlink.MAVLINK_MSG_ID_ATTITUDE: "attitude_hz",
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: "attitude_quaternion_hz",
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "local_position_ned_hz",
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "extended_sys_state_hz",
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: "sys_status_hz",
    mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: "highres_imu_hz",
}
# HIGHRES_IMU.fields_updated: accelerometer and gyro only (no magnetometer or barometer yet).
HIGHRES_IMU_ACCEL_GYRO = 0x3F
# PX4 answers these two commands whatever the target component, and also when sent to system 0.
BROADCAST_COMMANDS = (mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION)
# Unsigned framing without pymavlink objects (sim_bridge.mavfast) for the streamed messages ...
_TX_HEARTBEAT = FastEncoder(mavlink.MAVLink_heartbeat_message)
_TX_ATTITUDE = FastEncoder(mavlink.MAVLink_attitude_message)
_TX_ATTITUDE_QUATERNION = FastEncoder(mavlink.MAVLink_attitude_quaternion_message)
_TX_LOCAL_POSITION_NED = FastEncoder(mavlink.MAVLink_local_position_ned_message)
_TX_EXTENDED_SYS_STATE = FastEncoder(mavlink.MAVLink_extended_sys_state_message)
_TX_SYS_STATUS = FastEncoder(mavlink.MAVLink_sys_status_message)
_TX_HIGHRES_IMU = FastEncoder(mavlink.MAVLink_highres_imu_message)
# ... and for the two messages the ground station sends at its control and mocap rates.
_RX = FastDecoder([mavlink.MAVLink_set_attitude_target_message, mavlink.MAVLink_odometry_message])
MAVLINK_VERSION_BYTE = 3  # HEARTBEAT.mavlink_version as pymavlink fills it in


def parse_hand_datagram(data: bytes) -> tuple[float, float, float] | None:
    """The force of one hand datagram (`<3d`, world NED, N), or None when it is malformed."""
    if len(data) != HAND_DATAGRAM.size:
        return None
    force = HAND_DATAGRAM.unpack(data)
    if not all(math.isfinite(f) for f in force) or math.sqrt(sum(f * f for f in force)) > HAND_MAX_FORCE_N:
        return None
    return force


def read_hand_port(sock, stats: dict, sim, max_datagrams: int) -> float | None:
    """Read the hand datagrams waiting on `sock` (counted in `stats`, malformed ones dropped) and put
    the newest force on `sim`; the simulated time until which it holds (HAND_HOLD_S), or None if
    none was valid."""
    until = None
    for _ in range(max_datagrams):
        try:
            data = sock.recv(2048)
        except (BlockingIOError, InterruptedError):
            break
        except OSError:
            stats["hand_bad_packets"] += 1
            break
        force = parse_hand_datagram(data)
        if force is None:
            stats["hand_bad_packets"] += 1
            continue
        stats["hand_datagrams"] += 1
        sim.set_manual_force(force)
        until = sim.t_s + HAND_HOLD_S
    return until


def encode_param_value(value: float | int, param_type: int) -> float:
    """PX4 encodes params bytewise: an INT32's four bytes are sent as the float's four bytes."""
    if param_type == mavlink.MAV_PARAM_TYPE_INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_param_value(wire_value: float, param_type: int) -> float | int:
    """Inverse of encode_param_value."""
    if param_type == mavlink.MAV_PARAM_TYPE_INT32:
        return struct.unpack("<i", struct.pack("<f", wire_value))[0]
    return float(wire_value)


@dataclass(frozen=True)
class ExternalVision:
    """The last ODOMETRY from the ground station: stored and counted, not fused (the EKF is truth)."""

    t_sim_s: float
    frame_id: int
    position_ned_m: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float]
    estimator_type: int


class SimVehicle:
    """A simulated PX4 quadrotor on MAVLink 2 / UDP, streaming mocap of its true pose.

    On its own (`start()` / `async with`) it runs its own `Runner`; in a fleet the fleet's runner
    drives it (sim_bridge.fleet). `spawn_ned_m` is where it starts (world NED, on the floor);
    `scenario_delay_s` runs its scenario that much later (a fleet's stagger).
    """

    def __init__(
        self,
        config: SimConfig,
        scenario: Scenario | None = None,
        truth_log_path: str | Path | None = None,
        hand_address: str | None = None,
        *,
        spawn_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
        scenario_delay_s: float = 0.0,
    ) -> None:
        self.config = config
        self.sysid = config.mavlink.sysid
        self.compid = config.mavlink.compid
        self.body_name = config.mocap.body_name
        self.sim = Simulation(
            config, scenario, mocap_sink=self._on_mocap_frame, spawn_ned_m=spawn_ned_m, scenario_delay_s=scenario_delay_s
        )
        self.stats: dict[str, int] = dict.fromkeys(
            (
                "messages_received",
                "bad_packets",
                "foreign_sysid_packets",
                "setpoints_received",
                "odometry_received",
                "commands_received",
                "gcs_heartbeats",
                "handler_errors",
                "mocap_sent",
                "mocap_send_errors",
                "hand_datagrams",
                "hand_bad_packets",
                "datagrams",  # MAVLink datagrams received ...
                "rejected_datagrams",  # ... of which nothing passed the parser (malformed, unknown, signature)
                "unknown_messages",  # frames of a message id the dialect does not know (dropped)
                *("bad_signature", "replayed", "unsigned_rejected"),  # with a signing key (sim_bridge.signing)
            ),
            0,
        )
        self.external_vision: ExternalVision | None = None
        self.signing_key: bytes | None = None  # MAVLink 2 signing key (sim_bridge.signing): set before start()
        self._truth_log_path = truth_log_path
        self._truth_log: TruthLog | None = None
        self._param_names = list(self.sim.autopilot.px4)
        self._intervals_s = {msg_id: self._default_interval_s(msg_id) for msg_id in STREAM_RATE_KEYS}
        self._next_send_s: dict[int, float] = {}
        self._conn: Any = None
        self._fast = False  # unsigned: frame the high-rate traffic with sim_bridge.mavfast
        self._hand_address = hand_address
        self._hand_sock: socket.socket | None = None
        self._hand_until_s: float | None = None  # sim time at which the hand force lapses
        # The mocap pose also served as a real system serves it (sim_bridge.mocap_servers:
        # QualisysServer, NatNetServer): set before start(); each gets every frame at its send time.
        self.pose_servers: list[Any] = []
        self._runner: Runner | None = None
        self._own_runner: Runner | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._mono0_s = 0.0
        self._handlers = {
            "HEARTBEAT": self._on_heartbeat,
            "SET_ATTITUDE_TARGET": self._on_set_attitude_target,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "ODOMETRY": self._on_odometry,
            "PING": self._on_ping,
            "TIMESYNC": self._on_timesync,
        }
        self._fast_handlers = {
            mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: self._on_fast_set_attitude_target,
            mavlink.MAVLINK_MSG_ID_ODOMETRY: self._on_fast_odometry,
        }
        self._senders = {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self._send_heartbeat,
            mavlink.MAVLINK_MSG_ID_ATTITUDE: self._send_attitude,
            mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._send_attitude_quaternion,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._send_local_position_ned,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._send_extended_sys_state,
            mavlink.MAVLINK_MSG_ID_SYS_STATUS: self._send_sys_status,
            mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: self._send_highres_imu,
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._send_autopilot_version,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: self._send_home_position,
        }

    # --- lifecycle ----------------------------------------------------------------------------
    async def start(self) -> None:
        """Open the sockets and start its own runner (physics, telemetry, mocap); t_sim = 0 now."""
        runner = Runner([self], self.pose_servers, self.config.mocap.address)
        await runner.start()
        self._own_runner = runner

    async def stop(self) -> None:
        """Stop its runner, close the sockets and the truth log (a fleet's vehicles: Fleet.stop)."""
        if self._own_runner is not None:
            runner, self._own_runner = self._own_runner, None
            await runner.stop()

    def _open(self, runner: Runner) -> None:
        """Open this vehicle's sockets and truth log on the runner's loop and clock."""
        self._runner = runner
        self._loop = runner.loop
        self._mono0_s = runner.mono0_s
        if self._truth_log_path is not None:
            self._truth_log = TruthLog(self._truth_log_path, self._mono0_s)
            self.sim.truth_sink = self._truth_log.write
        self._conn = mavutil.mavlink_connection(self.config.mavlink.url, source_system=self.sysid, source_component=self.compid)
        if self.signing_key is not None:
            signing.setup(self._conn, self.signing_key, self.stats)
        self._fast = self.signing_key is None
        self._send_heartbeat()  # binds a udpout socket, so replies can reach us
        self._loop.add_reader(self._conn.port.fileno(), self._on_readable)
        if self._hand_address is not None:
            host, _, port = self._hand_address.rpartition(":")
            self._hand_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._hand_sock.setblocking(False)
            self._hand_sock.bind((host or "127.0.0.1", int(port)))
            self._loop.add_reader(self._hand_sock.fileno(), self._on_hand_readable)
        self._start_streams(self._loop.time())

    def _start_streams(self, now: float) -> None:
        """Streams due from loop time `now` (the runner gives its vehicles one phase: one wake-up)."""
        self._next_send_s = dict.fromkeys(STREAM_RATE_KEYS, now)
        self._next_send_s[mavlink.MAVLINK_MSG_ID_HEARTBEAT] = now + (self._intervals_s[mavlink.MAVLINK_MSG_ID_HEARTBEAT] or 0.0)

    def _close(self) -> None:
        if self._conn is not None:
            self._loop.remove_reader(self._conn.port.fileno())
            self._conn.close()
            self._conn = None
        if self._hand_sock is not None:
            self._loop.remove_reader(self._hand_sock.fileno())
            self._hand_sock.close()
            self._hand_sock = None
        if self._truth_log is not None:
            self._truth_log.close()
            self._truth_log = None
            self.sim.truth_sink = None
        self._runner = None

    async def __aenter__(self) -> SimVehicle:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    @property
    def local_address(self) -> tuple[str, int]:
        """(host, port) of the vehicle's MAVLink socket, for sending to it directly."""
        return self._conn.port.getsockname()

    @property
    def hand_address(self) -> tuple[str, int] | None:
        """(host, port) the hand socket is bound to (the real port when 0 was asked), or None."""
        return self._hand_sock.getsockname() if self._hand_sock is not None else None

    def set_manual_force(self, force_ned_n: Any) -> None:
        """A hand pushing the vehicle (world NED, N), added to the scenario until changed."""
        self._sync()
        self._hand_until_s = None
        self.sim.set_manual_force(force_ned_n)

    # --- the hand port ------------------------------------------------------------------------
    def _on_hand_readable(self) -> None:
        self._sync()
        until = read_hand_port(self._hand_sock, self.stats, self.sim, MAX_MESSAGES_PER_WAKEUP)
        if until is not None:
            self._hand_until_s = until

    # --- time ---------------------------------------------------------------------------------
    def _sync(self) -> None:
        """Bring the simulation up to the wall clock (letting go of a lapsed hand force on time)."""
        self._sync_to(time.monotonic() - self._mono0_s)

    def _sync_to(self, t_s: float) -> None:
        if self._hand_until_s is not None and self._hand_until_s <= t_s:
            self.sim.advance_to(self._hand_until_s)
            self.sim.set_manual_force((0.0, 0.0, 0.0))
            self._hand_until_s = None
        self.sim.advance_to(t_s)

    # --- mocap --------------------------------------------------------------------------------
    def _on_mocap_frame(self, frame: MocapFrame) -> None:
        if self._runner is not None:
            self._runner.on_mocap_frame(self, frame)

    def _mocap_datagram(self, frame: MocapFrame, capture_unix_s: float) -> bytes:
        return pack_mocap_datagram(frame, capture_unix_s, self.body_name)

    # --- receiving ----------------------------------------------------------------------------
    def _on_readable(self) -> None:
        self._sync()
        for _ in range(MAX_MESSAGES_PER_WAKEUP):
            try:
                data, addr = self._conn.port.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ECONNREFUSED while nobody listens
                self.stats["bad_packets"] += 1
                return
            self._on_datagram(data, addr)

    def _on_datagram(self, data: bytes, addr: Any) -> None:
        """Parse one datagram on its own: bad bytes count once in bad_packets, whatever their number."""
        if self._fast:
            decoded = _RX.decode(data)
            if decoded is not None:
                self._on_fast_datagram(decoded, addr)
                return
        self.stats["datagrams"] += 1
        try:
            msgs = self._conn.mav.parse_buffer(data) or []
            bad = False
        except Exception:  # pymavlink raises on some garbage even with robust parsing
            msgs, bad = [], True
        bad |= self._discard_partial_frame()
        passed = False
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                bad |= msg.reason != "Invalid signature"  # signature rejections: counted by sim_bridge.signing
                continue
            if isinstance(msg, mavlink.MAVLink_unknown):  # unknown ids bypass CRC and signature checks
                self.stats["unknown_messages"] += 1
                continue
            passed = True
            try:
                self._handle(msg)
            except Exception:
                self.stats["handler_errors"] += 1
                log.exception("error handling %s", msg)
        if bad:
            self.stats["bad_packets"] += 1
        if not passed:
            self.stats["rejected_datagrams"] += 1
        else:
            self._note_client(addr)

    def _note_client(self, addr: Any) -> None:
        if self._conn.udp_server:  # udpin: answer whoever sent a valid frame (pymavlink's clients)
            self._conn.clients.add(addr)
            self._conn.clients_last_alive[addr] = time.time()

    def _on_fast_datagram(self, frames: list[tuple[int, int, int, tuple]], addr: Any) -> None:
        """What _on_datagram does for valid unsigned frames, decoded by sim_bridge.mavfast."""
        self.stats["datagrams"] += 1
        for msg_id, src_system, src_component, values in frames:
            if src_system == self.sysid and src_component == self.compid:  # our own, looped back
                continue
            self.stats["messages_received"] += 1
            try:
                self._fast_handlers[msg_id](values)
            except Exception:
                self.stats["handler_errors"] += 1
                log.exception("error handling message %d %s", msg_id, values)
        self._note_client(addr)

    def _discard_partial_frame(self) -> bool:
        """Drop the bytes of an unfinished frame left by a datagram; True if there were any.

        pymavlink parses UDP as one byte stream; a datagram cut short (or a stray start byte) would
        otherwise swallow the start of the next, valid datagram. A UDP sender never splits a frame
        across datagrams, so leftover bytes here are garbage.
        """
        parser = self._conn.mav
        if parser.buf_len() == 0:
            return False
        parser.buf = bytearray()
        parser.buf_index = 0
        parser.expected_length = mavlink.HEADER_LEN_V1 + 2
        return True

    def _handle(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.stats["bad_packets"] += 1
            return
        if msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == self.compid:
            return  # our own packets, looped back
        self.stats["messages_received"] += 1
        handler = self._handlers.get(kind)
        if handler is not None:
            handler(msg)

    def _targets_me(self, msg: Any, any_system: bool = False, any_component: bool = False) -> bool:
        return self._targets(msg.target_system, msg.target_component, any_system, any_component)

    def _targets(self, target_system: int, target_component: int, any_system: bool = False, any_component: bool = False) -> bool:
        system_ok = target_system == self.sysid or (any_system and target_system == 0)
        component_ok = any_component or target_component in (self.compid, 0)
        if target_system not in (0, self.sysid):
            self.stats["foreign_sysid_packets"] += 1
        return system_ok and component_ok

    def _on_heartbeat(self, msg: Any) -> None:
        self.stats["gcs_heartbeats"] += 1

    def _on_set_attitude_target(self, msg: Any) -> None:
        self._setpoint(
            msg.target_system, msg.target_component, msg.type_mask,
            msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate, msg.thrust,
        )  # fmt: skip

    def _on_fast_set_attitude_target(self, v: tuple) -> None:
        # wire order: time_boot_ms, q[4], body_roll_rate, body_pitch_rate, body_yaw_rate, thrust,
        # target_system, target_component, type_mask
        self._setpoint(v[9], v[10], v[11], v[5], v[6], v[7], v[8])

    def _setpoint(self, target_system: int, target_component: int, mask: int, roll: float, pitch: float, yaw: float, thrust: float) -> None:
        if not self._targets(target_system, target_component, any_system=True):
            return
        self.stats["setpoints_received"] += 1
        # Bits 1/2/4 ignore a body rate, 64 the thrust; the attitude quaternion is not flown.
        rates = (
            0.0 if mask & mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE else roll,
            0.0 if mask & mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE else pitch,
            0.0 if mask & mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE else yaw,
        )
        self.sim.on_setpoint(None if mask & mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE else thrust, rates)

    def _on_odometry(self, msg: Any) -> None:
        self._vision(msg.frame_id, (msg.x, msg.y, msg.z), tuple(msg.q), msg.estimator_type)

    def _on_fast_odometry(self, v: tuple) -> None:
        # wire order: time_usec, x, y, z, q[4], vx, vy, vz, rates[3], pose_covariance[21],
        # velocity_covariance[21], frame_id, child_frame_id, reset_counter, estimator_type, quality
        self._vision(v[56], (v[1], v[2], v[3]), (v[4], v[5], v[6], v[7]), v[59])

    def _vision(self, frame_id: int, position: tuple, quat: tuple, estimator_type: int) -> None:
        self.stats["odometry_received"] += 1
        self.external_vision = ExternalVision(
            t_sim_s=self.sim.t_s, frame_id=frame_id, position_ned_m=position, quat_wxyz=quat, estimator_type=estimator_type
        )

    def _on_ping(self, msg: Any) -> None:
        # A ping to system 0 / component 0 is a request; one addressed to us answers our own.
        if msg.target_system == 0 and msg.target_component == 0:
            self._conn.mav.ping_send(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent())

    def _on_timesync(self, msg: Any) -> None:
        # tc1 == 0 is a request: answer with our clock (ns since boot), echoing theirs, like PX4.
        if msg.tc1 == 0:
            self._conn.mav.timesync_send(int(self.sim.t_s * 1e9), msg.ts1)

    # --- commands -----------------------------------------------------------------------------
    def _on_command_long(self, msg: Any) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(msg, params)

    def _on_command_int(self, msg: Any) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self._command(msg, params)

    def _command(self, msg: Any, params: tuple[float, ...]) -> None:
        broadcast = msg.command in BROADCAST_COMMANDS
        if not self._targets_me(msg, any_system=broadcast, any_component=broadcast):
            return
        self.stats["commands_received"] += 1
        try:
            result = self.sim.command(msg.command, params)
            if result is None:
                result = self._vehicle_command(msg.command, params)
        except Exception:  # a command we cannot handle is still answered, never left to time out
            self.stats["handler_errors"] += 1
            log.exception("error handling %s", msg)
            result = mavlink.MAV_RESULT_FAILED
        self._conn.mav.command_ack_send(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def _vehicle_command(self, command: int, params: tuple[float, ...]) -> int:
        """Commands the MAVLink module answers itself (PX4 sends the message, then the ACK)."""
        if command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_message_interval(int(params[0]), params[1])
        if command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            return mavlink.MAV_RESULT_ACCEPTED if self._send_message(int(params[0])) else mavlink.MAV_RESULT_DENIED
        if command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._send_autopilot_version()
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _default_interval_s(self, msg_id: int) -> float | None:
        rate_hz = getattr(self.config.telemetry, STREAM_RATE_KEYS[msg_id])
        return 1.0 / rate_hz if rate_hz > 0.0 else None

    def _set_message_interval(self, msg_id: int, interval_us: float) -> int:
        if msg_id not in STREAM_RATE_KEYS:
            return mavlink.MAV_RESULT_DENIED
        if interval_us < 0:
            self._intervals_s[msg_id] = None
        elif interval_us == 0:
            self._intervals_s[msg_id] = self._default_interval_s(msg_id)
        else:
            self._intervals_s[msg_id] = interval_us * 1e-6
        self._next_send_s[msg_id] = self._loop.time()
        return mavlink.MAV_RESULT_ACCEPTED

    # --- parameters ---------------------------------------------------------------------------
    def _param_type(self, name: str) -> int:
        is_int = isinstance(self.sim.autopilot.get_param(name), int)
        return mavlink.MAV_PARAM_TYPE_INT32 if is_int else mavlink.MAV_PARAM_TYPE_REAL32

    def _send_param(self, name: str) -> None:
        param_type = self._param_type(name)
        value = encode_param_value(self.sim.autopilot.get_param(name), param_type)
        self._conn.mav.param_value_send(name.encode(), value, param_type, len(self._param_names), self._param_names.index(name))

    def _on_param_request_list(self, msg: Any) -> None:
        if self._targets_me(msg):
            for name in self._param_names:
                self._send_param(name)

    def _on_param_request_read(self, msg: Any) -> None:
        if not self._targets_me(msg):
            return
        if msg.param_index >= 0:
            if msg.param_index < len(self._param_names):
                self._send_param(self._param_names[msg.param_index])
        elif msg.param_id in self._param_names:
            self._send_param(msg.param_id)  # like PX4, an unknown name gets no answer

    def _on_param_set(self, msg: Any) -> None:
        if not self._targets_me(msg):
            return
        name = msg.param_id
        if name not in self._param_names:
            self._status_text(mavlink.MAV_SEVERITY_INFO, f"[pm] unknown param: {name}")
            return
        try:
            value = validate_value("px4", name, decode_param_value(msg.param_value, self._param_type(name)))
            self.sim.set_param(name, value)
        except SimConfigError as e:
            self._status_text(mavlink.MAV_SEVERITY_WARNING, str(e))
        self._send_param(name)  # the echo confirms the value now in force

    def _status_text(self, severity: int, text: str) -> None:
        self._conn.mav.statustext_send(severity, text.encode()[:50])

    # --- sending ------------------------------------------------------------------------------
    def _send_due(self, now: float) -> float:
        """Send the streams that are due at loop time `now`; return when the next one is."""
        wake = now + MAX_TELEMETRY_SLEEP_S
        next_send = self._next_send_s
        for msg_id, interval_s in self._intervals_s.items():
            if interval_s is None:
                continue
            due_s = next_send[msg_id]
            if now >= due_s:
                self._senders[msg_id]()
                # Keep the phase (no drift), but never try to catch up a backlog.
                due_s = next_send[msg_id] = max(due_s + interval_s, now)
            if due_s < wake:
                wake = due_s
        return wake

    def _send_message(self, msg_id: int) -> bool:
        """Send one message by id; False if this vehicle does not have it."""
        sender = self._senders.get(msg_id)
        if sender is None:
            return False
        sender()
        return True

    def _time_boot_ms(self) -> int:
        return int(self.sim.t_s * 1000.0) & 0xFFFFFFFF

    def _send_heartbeat(self) -> None:
        autopilot = self.sim.autopilot
        base_mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if autopilot.armed:
            base_mode |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if self._fast:
            _TX_HEARTBEAT.send(
                self._conn, autopilot.custom_mode, mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base_mode,
                autopilot.system_status, MAVLINK_VERSION_BYTE,
            )  # fmt: skip
            return
        self._conn.mav.heartbeat_send(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base_mode, autopilot.custom_mode, autopilot.system_status
        )

    def _send_attitude(self) -> None:
        # The EKF's attitude and bias-corrected rates: the true ones here (Euler ZYX from R).
        quad = self.sim.quad
        r = quad._r
        yaw = math.atan2(r[3], r[0])
        pitch = -math.asin(min(max(r[6], -1.0), 1.0))
        roll = math.atan2(r[7], r[8])
        p, q, rr = quad._w
        if self._fast:
            _TX_ATTITUDE.send(self._conn, self._time_boot_ms(), roll, pitch, yaw, p, q, rr)
            return
        self._conn.mav.attitude_send(self._time_boot_ms(), roll, pitch, yaw, p, q, rr)

    def _send_attitude_quaternion(self) -> None:
        quad = self.sim.quad
        w, x, y, z = quat_wxyz_from_matrix(quad._r)
        p, q, r = quad._w
        if self._fast:
            _TX_ATTITUDE_QUATERNION.send(self._conn, self._time_boot_ms(), w, x, y, z, p, q, r, 0.0, 0.0, 0.0, 0.0)
            return
        self._conn.mav.attitude_quaternion_send(self._time_boot_ms(), w, x, y, z, p, q, r)

    def _send_local_position_ned(self) -> None:
        quad = self.sim.quad
        x, y, z = quad._p
        vx, vy, vz = quad._v
        if self._fast:
            _TX_LOCAL_POSITION_NED.send(self._conn, self._time_boot_ms(), x, y, z, vx, vy, vz)
            return
        self._conn.mav.local_position_ned_send(self._time_boot_ms(), x, y, z, vx, vy, vz)

    def _send_extended_sys_state(self) -> None:
        # PX4 reports vtol_state UNDEFINED for a vehicle that is not a VTOL.
        if self._fast:
            _TX_EXTENDED_SYS_STATE.send(self._conn, mavlink.MAV_VTOL_STATE_UNDEFINED, self.sim.autopilot.landed_state)
            return
        self._conn.mav.extended_sys_state_send(mavlink.MAV_VTOL_STATE_UNDEFINED, self.sim.autopilot.landed_state)

    def _send_sys_status(self) -> None:
        if self._fast:  # wire order: the u32s, load, voltage, current, drop rate, errors x5, remaining, extensions
            _TX_SYS_STATUS.send(self._conn, SENSORS, SENSORS, SENSORS, 250, 16200, -1, 0, 0, 0, 0, 0, 0, -1, 0, 0, 0)
            return
        self._conn.mav.sys_status_send(SENSORS, SENSORS, SENSORS, 250, 16200, -1, -1, 0, 0, 0, 0, 0, 0)

    def _send_highres_imu(self) -> None:
        # Raw, biased IMU (no EKF to remove the biases), body FRD, on the vehicle's boot clock.
        time_usec, (ax, ay, az), (gx, gy, gz) = self.sim.imu_sample()
        if self._fast:  # wire order: time_usec, acc, gyro, mag, abs/diff pressure, pressure_alt, temperature, fields_updated, id
            _TX_HIGHRES_IMU.send(
                self._conn, time_usec, ax, ay, az, gx, gy, gz, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, HIGHRES_IMU_ACCEL_GYRO, 0
            )
            return
        self._conn.mav.highres_imu_send(
            time_usec, ax, ay, az, gx, gy, gz, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, HIGHRES_IMU_ACCEL_GYRO, 0
        )

    def _send_autopilot_version(self) -> None:
        self._conn.mav.autopilot_version_send(
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, bytes(8), bytes(8), bytes(8), 0, 0, self.sysid
        )

    def _send_home_position(self) -> None:
        x, y, z = self.sim.spawn_ned_m
        self._conn.mav.home_position_send(
            HOME_LAT_DEG_E7, HOME_LON_DEG_E7, HOME_ALT_MM, x, y, z, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0
        )


class Runner:
    """Drives vehicles on one event loop and one clock (t_sim = 0 at `start()`).

    One physics task, one telemetry scheduler and one mocap clock for all of them, so a fleet costs
    its physics and its traffic, not N sets of timers. The mocap frames of all vehicles go out on
    one socket to `mocap_address` (one stream, as a real system's), one datagram per body, and the
    pose servers get one frame with every body at each capture instant.
    """

    def __init__(self, vehicles: list[SimVehicle], pose_servers: list[Any], mocap_address: str) -> None:
        self.vehicles = list(vehicles)
        self.pose_servers = pose_servers
        self.mocap_address = mocap_address
        self.loop: asyncio.AbstractEventLoop | None = None
        self.mono0_s = 0.0
        self._mocap_sock: socket.socket | None = None
        self._mocap_addr: tuple[str, int] | None = None
        self._index = {id(v): i for i, v in enumerate(self.vehicles)}
        self._pending: dict[float, list] = {}  # capture time -> [send time, [(vehicle, frame), ...]]
        self._mocap_timer: asyncio.TimerHandle | None = None
        self._tasks: list[asyncio.Task] = []
        self._opened: list[SimVehicle] = []

    def sim_clock(self) -> float:
        """Simulation time of the wall clock now."""
        return time.monotonic() - self.mono0_s

    async def start(self) -> None:
        self.loop = asyncio.get_running_loop()
        self.mono0_s = time.monotonic()
        try:
            host, _, port = self.mocap_address.rpartition(":")
            self._mocap_addr = (host, int(port))
            self._mocap_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._mocap_sock.setblocking(False)
            for vehicle in self.vehicles:
                self._opened.append(vehicle)
                vehicle._open(self)
            for server in self.pose_servers:
                await server.start(self.sim_clock)
        except BaseException:
            await self.stop()
            raise
        now = self.loop.time()
        for vehicle in self.vehicles:
            vehicle._start_streams(now)
        self._tasks = [asyncio.create_task(self._physics_task()), asyncio.create_task(self._telemetry_task())]
        for task in self._tasks:
            task.add_done_callback(self._report_task_failure)
        self._schedule_mocap()

    async def stop(self) -> None:
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        self._tasks = []
        if self._mocap_timer is not None:
            self._mocap_timer.cancel()
            self._mocap_timer = None
        self._pending.clear()
        for vehicle in self._opened:
            vehicle._close()
        self._opened = []
        if self._mocap_sock is not None:
            self._mocap_sock.close()
            self._mocap_sock = None
        for server in self.pose_servers:
            await server.stop()

    @staticmethod
    def _report_task_failure(task: asyncio.Task) -> None:
        # A dead physics or telemetry task would freeze the vehicles silently: say so loudly.
        if not task.cancelled() and task.exception() is not None:
            log.error("sim-vehicle task %s failed", task.get_coro().__name__, exc_info=task.exception())

    def sync_all(self) -> None:
        """Bring every vehicle up to the wall clock."""
        t_s = time.monotonic() - self.mono0_s
        for vehicle in self.vehicles:
            vehicle._sync_to(t_s)

    async def _physics_task(self) -> None:
        while True:
            self.sync_all()
            await asyncio.sleep(PHYSICS_TASK_PERIOD_S)

    async def _telemetry_task(self) -> None:
        loop = self.loop
        while True:
            self.sync_all()
            now = loop.time()
            wake = now + MAX_TELEMETRY_SLEEP_S
            for vehicle in self.vehicles:
                if vehicle._conn is not None:
                    wake = min(wake, vehicle._send_due(now))
            await asyncio.sleep(max(wake - loop.time(), 0.0))

    # --- mocap --------------------------------------------------------------------------------
    def on_mocap_frame(self, vehicle: SimVehicle, frame: MocapFrame) -> None:
        batch = self._pending.get(frame.capture_t_s)
        if batch is None:
            batch = self._pending[frame.capture_t_s] = [frame.send_t_s, []]
        batch[1].append((vehicle, frame))

    def _schedule_mocap(self, min_delay_s: float = 0.0) -> None:
        """Wake at the next frame's send time: a pending one's, or the next capture's + latency."""
        next_s = min((v.sim.mocap.next_capture_s + v.config.mocap.latency_s for v in self.vehicles), default=None)
        for send_s, _ in self._pending.values():
            if next_s is None or send_s < next_s:
                next_s = send_s
        if next_s is None:
            return
        delay_s = max(self.mono0_s + next_s - time.monotonic(), min_delay_s)
        self._mocap_timer = self.loop.call_at(self.loop.time() + delay_s, self._mocap_tick)

    def _mocap_tick(self) -> None:
        self._mocap_timer = None
        sent = False
        try:
            self.sync_all()  # captures every frame whose send time has come
            now_s = time.monotonic() - self.mono0_s
            for capture_s in sorted(self._pending):
                send_s, frames = self._pending[capture_s]
                if send_s <= now_s + 1e-6:
                    del self._pending[capture_s]
                    self._send_mocap(frames)
                    sent = True
        finally:
            if self._mocap_sock is not None:
                # Woken before the frame existed (a zero latency, within half a physics step): retry
                # shortly rather than at once.
                self._schedule_mocap(0.0 if sent else 0.0002)

    def _send_mocap(self, frames: list[tuple[SimVehicle, MocapFrame]]) -> None:
        if self._mocap_sock is None:
            return
        if self.pose_servers:
            by_vehicle: list[MocapFrame | None] = [None] * len(self.vehicles)
            for vehicle, frame in frames:
                by_vehicle[self._index[id(vehicle)]] = frame
            for server in self.pose_servers:
                if len(by_vehicle) > 1:
                    server.publish_frames(by_vehicle)
                elif by_vehicle[0] is not None:
                    server.publish(by_vehicle[0])
        frames.sort(key=lambda vf: self._index[id(vf[0])])
        capture_unix_s = unix_time_at(self.mono0_s + frames[0][1].capture_t_s)  # one instant: one stamp
        for vehicle, frame in frames:
            datagram = vehicle._mocap_datagram(frame, capture_unix_s)
            try:
                self._mocap_sock.sendto(datagram, self._mocap_addr)
                vehicle.stats["mocap_sent"] += 1
            except OSError:
                vehicle.stats["mocap_send_errors"] += 1  # nobody listening yet is normal for a mocap system
