"""The vehicle link over pymavlink (MAVLink 2), driven by asyncio.

The socket is registered with the event loop (`add_reader`), so receiving never blocks the control
tick; at most MAX_DATAGRAMS_PER_WAKEUP datagrams are read per wake-up, so a flood cannot starve it.
On UDP each datagram keeps the time the kernel received it (groundstation/rxtime.py): TIMESYNC's round
trips, the answers to the vehicle's own TIMESYNC requests and the IMU's arrival clock are measured
with it, so a datagram that waited in the socket while the loop ran a tick is not taken as late.
Only messages from the configured vehicle sysid/compid change the vehicle status; everything else is
counted (`status.counters`, shown as "link" in the daemon's --json):
  bad_data           datagrams with malformed bytes (bad CRC, cut short, garbage), dropped
  unknown            frames of a message id the dialect does not know (never authenticated), dropped
  foreign            valid frames from another sysid/compid, ignored
  bad_signature, replayed, unsigned_rejected   with [link] signing_key_file: see link/signing.py
  rejected_datagrams UDP datagrams of which nothing was accepted
On UDP each datagram is parsed on its own (a frame never spans datagrams), so a truncated one cannot
swallow the start of the next; replies go only to addresses the vehicle's accepted frames came from.
`on_frame(bytes)`, if set, sees every frame sent to its vehicle (or to all) and every frame accepted
from it (the flight log's .tlog). Several vehicles may share one connection (`MavlinkPort`).
"""

from __future__ import annotations

import asyncio
import hashlib
import math
import os
import struct
import time
from collections.abc import MutableMapping

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink picks its wire protocol

from fastcrc.crc16 import mcrf4xx  # noqa: E402  (what pymavlink's own CRC uses)
from pymavlink import mavutil  # noqa: E402

import numpy as np  # noqa: E402

from groundstation import rxtime  # noqa: E402
from groundstation.config import Config  # noqa: E402
from groundstation.link import px4  # noqa: E402
from groundstation.link.base import odometry_pose_covariance  # noqa: E402
from groundstation.link.signing import Signing, read_key  # noqa: E402
from groundstation.estimation.imu import ImuSample  # noqa: E402
from groundstation.link.timesync import VehicleClock  # noqa: E402
from groundstation.mocap.clock import RemoteClock  # noqa: E402
from groundstation.types import Command, LandedState, Pose, VehicleStatus  # noqa: E402

mavlink = mavutil.mavlink

IGNORE_ATTITUDE = 128  # SET_ATTITUDE_TARGET type_mask: rates and thrust only
ACK_TIMEOUT_S = 0.5
ACK_RETRIES = 3
MAX_DATAGRAMS_PER_WAKEUP = 100
SIGNING_LINK_ID = 0
TIMESYNC_FAST_S, TIMESYNC_FAST_HZ, TIMESYNC_HZ = 3.0, 10.0, 2.0  # quick to sync at connect, then enough to follow the drift


_HEADER_V2 = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sysid, compid, msgid low 16, high 8
_CRC = struct.Struct("<H")
_SIGN_TAIL = struct.Struct("<BQ")  # link id, then the 48-bit timestamp (its first 6 bytes)
_SETPOINT_PAYLOAD = mavlink.MAVLink_set_attitude_target_message.unpacker  # wire order: "<I4fffffBBB"
_ODOMETRY_HEAD = struct.Struct("<Q7f")  # time_usec, x, y, z, q: ODOMETRY's payload up to q (wire order)


class FrameEncoder:
    """pymavlink's `MAVLink.send(msg)` for one message type, without building the message object.

    pymavlink spends ~40 µs (SET_ATTITUDE_TARGET) to ~60 µs (ODOMETRY) per frame on its generic
    path (message object, header object, bytearray appends); the two messages of every control
    tick are packed here instead, byte for byte as `MAVLink_message._pack` does in MAVLink 2:
    trailing zeros of the payload cut (at least one byte left), CRC with the message's crc_extra,
    the connection's sequence number and counters, and, with signing on (`mav.signing`, set up by
    link.signing), the same 13-byte signature: link id, 48-bit timestamp, SHA-256(key + frame)[:6],
    the timestamp then advanced by one. tests/safety/test_fast_encoders.py compares both.
    """

    __slots__ = ("msg_id", "_extra", "_id_low", "_id_high")

    def __init__(self, msg_class):
        self.msg_id = msg_class.id
        self._extra = bytes([msg_class.crc_extra])
        self._id_low, self._id_high = msg_class.id & 0xFFFF, msg_class.id >> 16

    def frame(self, mav, payload: bytes) -> bytes:
        """The frame for `payload` (the full wire-order payload); advances seq, counters, signing."""
        payload = payload.rstrip(b"\0") or b"\0"  # MAVLink 2 payload truncation
        signing = mav.signing
        signed = signing.sign_outgoing
        buf = _HEADER_V2.pack(mavlink.PROTOCOL_MARKER_V2, len(payload), mavlink.MAVLINK_IFLAG_SIGNED if signed else 0,
                              0, mav.seq, mav.srcSystem, mav.srcComponent, self._id_low, self._id_high) + payload
        buf += _CRC.pack(mcrf4xx(self._extra, mcrf4xx(memoryview(buf)[1:], 0xFFFF)))
        if signed:
            buf += _SIGN_TAIL.pack(signing.link_id, signing.timestamp)[:7]
            buf += hashlib.sha256(signing.secret_key + buf).digest()[:6]
            signing.timestamp += 1
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)
        return buf


_IMU_ID, _IMU_EXTRA = mavlink.MAVLink_highres_imu_message.id, bytes([mavlink.MAVLink_highres_imu_message.crc_extra])
_IMU_PAYLOAD = mavlink.MAVLink_highres_imu_message.unpacker  # "<Q13fHB": time_usec, xacc, yacc, zacc, …


def highres_imu_fields(data: bytes) -> tuple[int, int, int, tuple] | None:
    """(seq, sysid, compid, HIGHRES_IMU's fields in wire order) when `data` is exactly one unsigned,
    valid MAVLink 2 HIGHRES_IMU frame, else None (pymavlink then parses the datagram and counts it).

    Half of what a vehicle sends at 200 Hz; pymavlink's parser spends ~8 µs hot (~35 in the daemon)
    a frame on its generic path, this one ~2: the same checks (length, CRC with the message's
    crc_extra), the payload's truncated zeros restored. tests/safety/test_fast_encoders.py holds
    the two together."""
    n = len(data)
    if n < 12 or data[0] != mavlink.PROTOCOL_MARKER_V2 or data[2] != 0:  # incompat flags 0: unsigned
        return None
    length = data[1]
    if n != length + 12 or length > _IMU_PAYLOAD.size or data[7] != _IMU_ID or data[8] or data[9]:
        return None
    if _CRC.unpack_from(data, n - 2)[0] != mcrf4xx(_IMU_EXTRA, mcrf4xx(memoryview(data)[1:n - 2], 0xFFFF)):
        return None
    return data[4], data[5], data[6], _IMU_PAYLOAD.unpack(data[10:n - 2] + bytes(_IMU_PAYLOAD.size - length))


SETPOINT_ENCODER = FrameEncoder(mavlink.MAVLink_set_attitude_target_message)
ODOMETRY_ENCODER = FrameEncoder(mavlink.MAVLink_odometry_message)
# pymavlink picks MAVLink 1 or 2 once, at import (MAVLINK20 above): the encoders only know 2
FAST_ENCODING = float(mavlink.WIRE_PROTOCOL_VERSION) == 2.0


class FanOut(MutableMapping):
    """Counters of a shared port: every increment lands in each vehicle link's own counters."""

    def __init__(self):
        self.targets: list[dict[str, int]] = []

    def __getitem__(self, key: str) -> int:
        return self.targets[0].get(key, 0) if self.targets else 0

    def __setitem__(self, key: str, value: int) -> None:
        delta = value - self[key]
        for counters in self.targets:
            counters[key] = counters.get(key, 0) + delta

    def __delitem__(self, key: str) -> None:
        for counters in self.targets:
            counters.pop(key, None)

    def __iter__(self):
        return iter(self.targets[0] if self.targets else ())

    def __len__(self) -> int:
        return len(self.targets[0]) if self.targets else 0


class MavlinkPort:
    """One MAVLink connection (UDP, TCP or serial) and the vehicle links on it, by (sysid, compid).

    A vehicle's own link has a port to itself; vehicles that share a radio or one UDP endpoint share
    a port: each then hears every frame on the wire (its counters count the wire's garbage and the
    other vehicles' frames as foreign) and obeys only frames from its own sysid/compid."""

    def __init__(self, cfg: Config, url: str):
        self.url = url
        key = read_key(cfg.link.signing_key_file) if cfg.link.signing_key_file else None
        self.conn = mavutil.mavlink_connection(
            url, source_system=cfg.link.gcs_sysid, source_component=cfg.link.gcs_compid,
            dialect="common", autoreconnect=True)
        self.conn.mav.robust_parsing = True
        self.conn.mav.set_send_callback(self._on_sent)
        self.counters = FanOut()
        # With a key nothing unsigned is accepted, not even HEARTBEAT: the vehicle signs its own, and an
        # unsigned "disarmed" heartbeat would otherwise make us believe it landed.
        self.signing = Signing(self.conn, key, self.counters, SIGNING_LINK_ID) if key else None
        self.links: dict[tuple[int, int], MavlinkLink] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._heartbeat: asyncio.Task | None = None
        self.rx_ns = 0  # when the datagram (or stream chunk) being handled was received, time.monotonic_ns()
        self._stamped = False  # SO_TIMESTAMPNS_NEW set on the socket

    def attach(self, link: "MavlinkLink") -> None:
        if link.target in self.links:
            raise ValueError(f"two links for vehicle sysid {link.target[0]} on {self.url}")
        self.links[link.target] = link
        self.counters.targets.append(link.status.counters)
        if self.signing is not None:
            for name in ("bad_signature", "replayed", "unsigned_rejected"):
                link.status.counters.setdefault(name, 0)

    def open(self) -> None:
        """Start reading and sending our heartbeat (once, whichever link connects first)."""
        if self._loop is None:
            self._loop = asyncio.get_running_loop()
            self._stamped = isinstance(self.conn, mavutil.mavudp) and rxtime.enable(self.conn.port)
            self._loop.add_reader(self.conn.port.fileno(), self._on_readable)
            self._heartbeat = asyncio.create_task(self._heartbeat_task())

    def release(self, link: "MavlinkLink") -> None:
        """A link is done with the port; the last one closes it."""
        self.links.pop(link.target, None)
        if link.status.counters in self.counters.targets:
            self.counters.targets.remove(link.status.counters)
        if self.links:
            return
        if self._heartbeat is not None:
            self._heartbeat.cancel()
        if self._loop is not None:
            self._loop.remove_reader(self.conn.port.fileno())
        self.conn.close()

    async def _heartbeat_task(self) -> None:
        while True:
            self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                         mavlink.MAV_STATE_ACTIVE)
            await asyncio.sleep(1.0)

    # ---- receiving --------------------------------------------------------------------------
    def _on_readable(self) -> None:
        if not isinstance(self.conn, mavutil.mavudp):  # a byte stream (serial, TCP): pymavlink frames it
            self._read_stream()
            return
        sock = self.conn.port
        if self._stamped:  # the kernel's UNIX-time stamps onto time.monotonic's clock
            realtime_ahead_ns = time.time_ns() - time.monotonic_ns()
        for _ in range(MAX_DATAGRAMS_PER_WAKEUP):
            try:
                if self._stamped:
                    data, ancillary, _, addr = sock.recvmsg(65535, rxtime.ANCILLARY_BYTES)
                    stamp = rxtime.stamp_ns(ancillary)
                    self.rx_ns = time.monotonic_ns() if stamp is None else stamp - realtime_ahead_ns
                else:
                    data, addr = sock.recvfrom(65535)
                    self.rx_ns = time.monotonic_ns()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ECONNREFUSED on udpout while nobody listens
                self.counters["bad_data"] += 1
                return
            self._on_datagram(data, addr)

    def _on_datagram(self, data: bytes, addr) -> None:
        if self.signing is None and self._fast_imu(data):
            self._accepted_from(addr)
            return
        counters, mav = self.counters, self.conn.mav
        try:
            msgs = mav.parse_buffer(data) or []
            bad = False
        except Exception:  # pymavlink raises on some garbage even when parsing robustly
            msgs, bad = [], True
        if mav.buf_len() > 0:  # an unfinished frame: garbage, since UDP never splits one
            bad = True
            mav.buf, mav.buf_index, mav.expected_length = bytearray(), 0, mavlink.HEADER_LEN_V1 + 2
        accepted = False
        for msg in msgs:
            verdict = self._handle(msg)
            bad |= verdict is None
            accepted |= verdict is True
        if bad:
            counters["bad_data"] += 1
        if not accepted:
            counters["rejected_datagrams"] += 1
        else:
            self._accepted_from(addr)

    def _accepted_from(self, addr) -> None:
        if self.conn.udp_server and addr not in self.conn.clients:
            self.conn.clients.add(addr)  # where our own frames go (pymavlink adds any sender)
            self.conn.clients_last_alive[addr] = time.time()

    def _fast_imu(self, data: bytes) -> bool:
        """A datagram that is one HIGHRES_IMU frame of one of our vehicles, handled as _handle would
        without pymavlink's parser (highres_imu_fields) and without a message object (on_message's
        observers do not see it); False: not one, and the general path takes it."""
        fields = highres_imu_fields(data)
        if fields is None:
            return False
        seq, sysid, compid, values = fields
        link = self.links.get((sysid, compid))
        if link is None:
            return False
        self.counters["rx"] += 1
        for other in self.links.values():
            if other is not link:
                other.status.counters["foreign"] += 1
        if link.on_frame is not None:
            link.on_frame(data)
        link.count_sequence(seq)
        link.accept_highres_imu(values[0], values[1:4])
        return True

    def _read_stream(self) -> None:
        for _ in range(MAX_DATAGRAMS_PER_WAKEUP):
            self.rx_ns = time.monotonic_ns()
            try:
                msg = self.conn.recv_msg()
            except (OSError, ValueError, IndexError):  # pymavlink raises these on some garbage
                self.counters["bad_data"] += 1
                return
            if msg is None:
                return
            if self._handle(msg) is None:
                self.counters["bad_data"] += 1

    def _handle(self, msg) -> bool | None:
        """True: accepted from one of our vehicles; False: ignored (counted); None: malformed (caller counts)."""
        counters = self.counters
        if msg.get_type() == "BAD_DATA":
            # a signature rejection is counted by Signing, the rest as bad_data by the caller
            return False if getattr(msg, "reason", "") == "Invalid signature" else None
        if isinstance(msg, mavlink.MAVLink_unknown):  # unknown ids bypass CRC and signature checks
            counters["unknown"] += 1
            return False
        counters["rx"] += 1
        link = self.links.get((msg.get_srcSystem(), msg.get_srcComponent()))
        for other in self.links.values():
            if other is not link:
                other.status.counters["foreign"] += 1
        if link is None:
            return False
        if link.on_frame is not None:
            link.on_frame(bytes(msg.get_msgbuf()))
        link.count_sequence(msg.get_seq())
        link.accept(msg)
        return True

    def _on_sent(self, msg) -> None:
        self.sent_frame(getattr(msg, "target_system", 0), bytes(msg.get_msgbuf()))

    def sent_frame(self, target_system: int, frame: bytes) -> None:
        """A frame we sent, to the .tlog of the links it was for (target 0: all of them)."""
        for link in self.links.values():
            if link.on_frame is not None and target_system in (0, link.target[0]):
                link.on_frame(frame)


class MavlinkLink:
    def __init__(self, cfg: Config, url: str | None = None, port: MavlinkPort | None = None):
        self.cfg = cfg
        self.url = url or cfg.link.url
        self.status = VehicleStatus(counters={
            "rx": 0, "bad_data": 0, "foreign": 0, "heartbeats": 0, "setpoints_sent": 0,
            "rejected_setpoints": 0, "odometry_sent": 0, "acks": 0, "unknown": 0, "rejected_datagrams": 0,
        })
        self.on_message = None  # optional callback(msg) for observers: every message but HIGHRES_IMU (on_imu)
        self.on_frame = None  # optional callback(bytes): every frame sent or accepted (the .tlog)
        self.target = (cfg.vehicle.sysid, cfg.vehicle.compid)
        self._port = port or MavlinkPort(cfg, self.url)
        self._port.attach(self)
        self._conn = self._port.conn
        self.signing = self._port.signing
        self._boot_s = time.monotonic()
        self._acks: dict[int, asyncio.Future] = {}
        self._params: dict[str, asyncio.Future] = {}
        self._heartbeat_seen = asyncio.Event()
        self._odo_cov = odometry_pose_covariance(cfg, math.nan)
        self._odo_tail = _odometry_tail(self._odo_cov)
        self.clock = VehicleClock()  # the vehicle's boot clock (time_boot_ms, time_usec) against time.monotonic()
        self._imu_clock = RemoteClock()  # until TIMESYNC has answered: the fastest arrival
        self.on_imu = None  # optional callback(ImuSample): HIGHRES_IMU's accelerometer, on our clock
        self._timesync: asyncio.Task | None = None
        self._last_seq: int | None = None
        self._frames_seen = self._frames_lost = 0

    # ---- lifecycle --------------------------------------------------------------------------
    async def connect(self) -> None:
        self._port.open()
        self._timesync = asyncio.create_task(self._timesync_task())
        try:
            await asyncio.wait_for(self._heartbeat_seen.wait(), self.cfg.link.heartbeat_timeout_s)
        except asyncio.TimeoutError:
            c = self.status.counters
            hint = ""
            if self.signing is not None and c["unsigned_rejected"] + c["bad_signature"] + c["replayed"]:
                hint = (f" ({c['unsigned_rejected']} unsigned and {c['bad_signature'] + c['replayed']} wrongly "
                        f"signed frames rejected: does the vehicle sign with the same key?)")
            raise TimeoutError(f"no heartbeat from vehicle sysid {self.target[0]} on {self.url} "
                               f"within {self.cfg.link.heartbeat_timeout_s:.0f} s{hint}") from None

    def close(self) -> None:
        if self._timesync is not None:
            self._timesync.cancel()
        self._port.release(self)

    async def _timesync_task(self) -> None:
        started = time.monotonic()
        while True:
            self._conn.mav.timesync_send(0, time.monotonic_ns())
            fast = time.monotonic() - started < TIMESYNC_FAST_S
            await asyncio.sleep(1.0 / (TIMESYNC_FAST_HZ if fast else TIMESYNC_HZ))

    # ---- receiving (from the port: a valid frame of our vehicle) ---------------------------
    def accept(self, msg) -> None:
        kind = msg.get_type()
        rx_ns = self._port.rx_ns
        self.status.last_rx_t_s = rx_ns * 1e-9
        if self.on_message is not None:
            self.on_message(msg)
        if kind == "HEARTBEAT":
            self._on_heartbeat(msg, rx_ns * 1e-9)
        elif kind == "EXTENDED_SYS_STATE":
            try:
                self.status.landed_state = LandedState(msg.landed_state)
            except ValueError:
                self.status.landed_state = LandedState.UNDEFINED
        elif kind == "COMMAND_ACK":
            self.status.counters["acks"] += 1
            fut = self._acks.get(msg.command)
            if fut is not None and not fut.done() and msg.result != mavlink.MAV_RESULT_IN_PROGRESS:
                fut.set_result(msg.result)
        elif kind == "HIGHRES_IMU" and self.on_imu is not None:
            self._on_imu(msg.time_usec, (msg.xacc, msg.yacc, msg.zacc), rx_ns * 1e-9)
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:  # the vehicle's request: our clock, the one ODOMETRY's time_usec is on
                # read later than it arrived (the loop busy with a tick), the answer is stamped with
                # the middle of its wait here: the vehicle, which puts tc1 at the middle of its round
                # trip, is then not misled by that wait
                self._conn.mav.timesync_send((rx_ns + time.monotonic_ns()) // 2, msg.ts1)
            else:
                self.clock.on_reply(msg.tc1, msg.ts1, rx_ns)
        elif kind == "PARAM_VALUE":
            fut = self._params.get(msg.param_id)
            if fut is not None and not fut.done():
                fut.set_result(float(msg.param_value))

    def _on_heartbeat(self, msg, rx_s: float) -> None:
        st = self.status
        st.connected = True
        st.heartbeat_t_s = rx_s
        st.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        st.custom_mode = msg.custom_mode
        st.flight_mode = px4.mode_name(msg.custom_mode)
        st.system_status = msg.system_status
        st.counters["heartbeats"] += 1
        self._heartbeat_seen.set()

    def accept_highres_imu(self, time_usec: int, accel_frd_m_s2: tuple[float, float, float]) -> None:
        """accept() of a HIGHRES_IMU frame, from its fields (the port's fast path)."""
        rx_s = self._port.rx_ns * 1e-9
        self.status.last_rx_t_s = rx_s
        if self.on_imu is not None:
            self._on_imu(time_usec, accel_frd_m_s2, rx_s)

    def _on_imu(self, time_usec: int, accel: tuple[float, float, float], rx_s: float) -> None:
        if not all(math.isfinite(a) for a in accel):
            self.status.counters["bad_imu"] = self.status.counters.get("bad_imu", 0) + 1
            return
        t_vehicle_s = time_usec * 1e-6
        # TIMESYNC's clock once it has answered (it stays synced), the fastest arrivals until then
        t_s = self.clock.to_local_s(t_vehicle_s)
        if t_s is None:
            t_s = self._imu_clock.to_local(t_vehicle_s, rx_s)
        self.on_imu(ImuSample(t_s, np.array(accel)))

    def count_sequence(self, seq: int) -> None:
        """A frame of this vehicle's with sequence number `seq`: the gap since the last one is lost
        frames, as pymavlink's post_message counts them (which also files every message away for
        its recv_match, ~30 µs a frame that this link never reads back)."""
        if self._last_seq is not None:
            self._frames_lost += (seq - self._last_seq - 1) % 256
        self._last_seq = seq
        self._frames_seen += 1

    @property
    def packet_loss_percent(self) -> float:
        """Sequence-number loss of this vehicle's stream (count_sequence)."""
        total = self._frames_seen + self._frames_lost
        return 100.0 * self._frames_lost / total if total else 0.0

    # ---- sending ----------------------------------------------------------------------------
    def _boot_ms(self) -> int:
        return int((time.monotonic() - self._boot_s) * 1000) & 0xFFFFFFFF

    def send(self, cmd: Command, pose: Pose | None = None) -> bool:
        """The setpoint, and `pose` (if given) as ODOMETRY in the same datagram: one sendto a tick
        instead of two, and one datagram for the vehicle to read (PX4 and sim_bridge parse every
        frame of a datagram). A refused setpoint still lets the pose go, alone."""
        rates = cmd.rates_frd_rad_s
        p, q, r = rates.tolist() if type(rates) is np.ndarray else (float(v) for v in rates)
        thrust = float(cmd.thrust_norm)
        # the last line of defence: nothing non-finite or out of range ever reaches the autopilot
        # (thrust in [0, 1] is finite; a NaN fails the comparison)
        if not (0.0 <= thrust <= 1.0 and math.isfinite(p) and math.isfinite(q) and math.isfinite(r)):
            self.status.counters["rejected_setpoints"] += 1
            if pose is not None:
                self.send_pose(pose)
            return False
        if FAST_ENCODING:
            conn = self._conn
            sysid, compid = self.target
            frame = SETPOINT_ENCODER.frame(conn.mav, _SETPOINT_PAYLOAD.pack(
                self._boot_ms(), 1.0, 0.0, 0.0, 0.0, p, q, r, thrust, sysid, compid, IGNORE_ATTITUDE))
            odometry = b"" if pose is None else self._odometry_frame(pose)
            conn.write(frame + odometry)
            self._port.sent_frame(sysid, frame)
            if odometry:
                self._sent_odometry(odometry)
        else:
            self._conn.mav.set_attitude_target_send(
                self._boot_ms(), *self.target, IGNORE_ATTITUDE, [1.0, 0.0, 0.0, 0.0], p, q, r, thrust)
            if pose is not None:
                self.send_pose(pose)
        self.status.counters["setpoints_sent"] += 1
        return True

    def send_pose(self, pose: Pose) -> None:
        if FAST_ENCODING:
            frame = self._odometry_frame(pose)
            self._conn.write(frame)
            self._sent_odometry(frame)
            return
        x, y, z, qw, qx, qy, qz = _pose_floats(pose)
        nan = math.nan
        self._conn.mav.odometry_send(
            int(pose.t_s * 1e6), mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
            x, y, z, [qw, qx, qy, qz], nan, nan, nan, nan, nan, nan,
            self._odo_cov, [nan] * 21, 0, mavlink.MAV_ESTIMATOR_TYPE_VISION, 100)
        self.status.counters["odometry_sent"] += 1

    def _odometry_frame(self, pose: Pose) -> bytes:
        """ODOMETRY for `pose`, stamped with its capture time on the clock our TIMESYNC answers
        carry (PX4 maps it onto its own); everything after q is the same in every frame (_odo_tail)."""
        return ODOMETRY_ENCODER.frame(
            self._conn.mav, _ODOMETRY_HEAD.pack(int(pose.t_s * 1e6), *_pose_floats(pose)) + self._odo_tail)

    def _sent_odometry(self, frame: bytes) -> None:
        self._port.sent_frame(0, frame)  # ODOMETRY has no target: every link's .tlog, as pymavlink's callback
        self.status.counters["odometry_sent"] += 1

    async def command(self, command: int, *params: float) -> int | None:
        """COMMAND_LONG with retries; the MAV_RESULT of its ACK, or None if none came."""
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(ACK_RETRIES):
            fut = asyncio.get_running_loop().create_future()
            self._acks[command] = fut
            self._conn.mav.command_long_send(*self.target, command, attempt, *p)
            try:
                return await asyncio.wait_for(fut, ACK_TIMEOUT_S)
            except asyncio.TimeoutError:
                continue
            finally:
                self._acks.pop(command, None)
        return None

    async def arm(self) -> bool:
        ok = await self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
        if ok:  # the next heartbeat will say so too, up to a second later
            self.status.armed = True
        return ok

    async def disarm(self, force: bool = False) -> bool:
        ok = await self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                px4.KILL_MAGIC if force else 0) == mavlink.MAV_RESULT_ACCEPTED
        if ok:
            self.status.armed = False
        return ok

    async def set_mode(self, main: int, sub: int = 0) -> bool:
        return await self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                  main, sub) == mavlink.MAV_RESULT_ACCEPTED

    async def set_offboard(self) -> bool:
        return await self.set_mode(px4.MAIN_OFFBOARD)

    async def land(self) -> bool:
        return await self.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan,
                                  math.nan) == mavlink.MAV_RESULT_ACCEPTED

    async def read_param(self, name: str, timeout_s: float = 1.0) -> float | None:
        for _ in range(ACK_RETRIES):
            fut = asyncio.get_running_loop().create_future()
            self._params[name] = fut
            self._conn.mav.param_request_read_send(*self.target, name.encode(), -1)
            try:
                return await asyncio.wait_for(fut, timeout_s / ACK_RETRIES)
            except asyncio.TimeoutError:
                continue
            finally:
                self._params.pop(name, None)
        return None

    async def set_param(self, name: str, value: float, timeout_s: float = 1.0) -> bool:
        """PARAM_SET of a float parameter; True once the vehicle echoes the new value."""
        for _ in range(ACK_RETRIES):
            fut = asyncio.get_running_loop().create_future()
            self._params[name] = fut
            self._conn.mav.param_set_send(*self.target, name.encode(), float(value), mavlink.MAV_PARAM_TYPE_REAL32)
            try:
                echoed = await asyncio.wait_for(fut, timeout_s / ACK_RETRIES)
                return abs(echoed - value) <= 1e-6 * max(1.0, abs(value))
            except asyncio.TimeoutError:
                continue
            finally:
                self._params.pop(name, None)
        return False


def _pose_floats(pose: Pose) -> tuple[float, ...]:
    """x, y, z (NED m), qw, qx, qy, qz (FRD → NED) of a pose, as Python floats."""
    p, q = pose.position_ned_m, pose.q_frd_to_ned
    return (*(p.tolist() if type(p) is np.ndarray else (float(v) for v in p)),
            *(q.tolist() if type(q) is np.ndarray else (float(v) for v in q)))


def _odometry_tail(pose_covariance) -> bytes:
    """ODOMETRY's payload after q, which never changes: velocity and rates unknown (NaN), the pose
    covariance, velocity covariance unknown, frames, reset counter 0, estimator VISION, quality 100.
    The wire order of MAVLink_odometry_message.unpacker ("<Qfff4fffffff21f21fBBBBb") after q."""
    nan = math.nan
    return struct.pack("<6f21f21fBBBBb", *([nan] * 6), *pose_covariance, *([nan] * 21),
                       mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, 0,
                       mavlink.MAV_ESTIMATOR_TYPE_VISION, 100)
