"""The simulated vehicle's mocap pose served as the real systems serve it, so the real client
libraries (qtm-rt, natnet, libmotioncapture) connect to it unchanged.

- `QualisysServer`: a QTM RT server, TCP (QTM's little-endian port; 22223 on a real QTM). Packets are
  `<II` (size including the header, type) + payload; commands and their answers are NUL-terminated
  strings; `Version x.y` is negotiated (1.8 … 1.25 here); `GetParameters 6D` answers with the 6D
  settings as XML (the body names, in stream order); `StreamFrames AllFrames|Frequency:n|
  FrequencyDivisor:n 6D` streams data packets `<qII` (timestamp µs, frame number, component count)
  + 6D component `<II` (size, type 5) `<Ihh` (body count, 2D drop rate, out-of-sync rate) + per body
  `<3f` position (mm) `<9f` rotation matrix (body → global, column-major), in QTM's Z-up global frame
  (x forward, y left, z up); NaN for a body that is not tracked. `StreamFrames Stop` stops.
- `NatNetServer`: a Motive NatNet 3.1 server, UDP. Requests on the command port: NAT_CONNECT →
  NAT_SERVERINFO (name, Motive and NatNet versions, high-resolution clock rate, data port,
  multicast flag and group), NAT_REQUEST_MODELDEF → NAT_MODELDEF (rigid body names and ids),
  NAT_KEEPALIVE, NAT_REQUEST_FRAMEOFDATA. Frames (NAT_FRAMEOFDATA) go to every unicast client (the
  address its requests come from, as Motive does) and, when a group is set, to the multicast group
  on the data port (command port + 1). Rigid bodies: id, position (m), quaternion (x, y, z, w) in
  Motive's default Y-up world (x, y up, z), mean marker error, params (bit 0 = tracked); the
  suffix carries the frame timestamp (s) and the camera mid-exposure, data-received and transmit
  stamps on a 10 MHz clock.

Both serve a static `calibration_wand` first, then the vehicle (config body_name) or, for a fleet
in one process, every vehicle's body in fleet order, all in one frame per capture instant as a real
system's frame carries all its bodies (`publish_frames`; a missing one is sent as not tracked), so
a client must pick its body by name. Their clocks are the simulation's (time since the vehicle
started), as a real system's is its own: nothing here is synchronised with the ground station.
Frame conversions from NED/FRD are done here on plain floats (checked against scipy in the tests),
independently of groundstation/frames.py.
"""

from __future__ import annotations

import asyncio
import math
import socket
import struct
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from sim_bridge.mocap import MocapFrame
from sim_bridge.params import SimConfigError

DECOY_BODY = "calibration_wand"
DECOY_POSITION_NED_M = (1.5, -0.5, -0.02)  # lying on the floor, rotated 30° about the vertical
DECOY_QUAT_WXYZ = (math.cos(math.pi / 12), 0.0, 0.0, math.sin(math.pi / 12))

# NED → the systems' worlds: v_system = C^T v_ned (C = the system's axes in NED, a proper rotation).
Z_UP_IN_NED = np.diag([1.0, -1.0, -1.0])
Y_UP_IN_NED = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def parse_host_port(option: str, value: str) -> tuple[str, int]:
    host, sep, port = value.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise SimConfigError(f"{option} {value!r}: expected HOST:PORT")
    return host, int(port)


@dataclass(frozen=True)
class BodyPose:
    """One rigid body in a system's own world: position (m), rotation body → world as a matrix and
    as a quaternion (x, y, z, w)."""

    name: str
    position_m: np.ndarray
    r_body_to_world: np.ndarray
    quat_xyzw: tuple[float, float, float, float]
    tracked: bool


def _quat_to_matrix(w: float, x: float, y: float, z: float) -> np.ndarray:
    """Rotation matrix of the (normalised) quaternion (w, x, y, z)."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
    ])  # fmt: skip


def to_system(c: np.ndarray, position_ned_m, quat_wxyz) -> tuple[np.ndarray, np.ndarray, tuple]:
    """(position, rotation matrix, quaternion x, y, z, w) in a system's world whose axes are C in NED:
    v_sys = Cᵀ v_ned and R_sys = Cᵀ R C, whose quaternion is (w, Cᵀ v) since Cᵀ is a rotation."""
    w, x, y, z = quat_wxyz
    r_ned = _quat_to_matrix(w, x, y, z)
    vx, vy, vz = c.T @ np.array([x, y, z])
    return c.T @ np.asarray(position_ned_m, float), c.T @ r_ned @ c, (float(vx), float(vy), float(vz), float(w))


_DECOYS: dict[int, BodyPose] = {}


def _decoy(c: np.ndarray) -> BodyPose:
    decoy = _DECOYS.get(id(c))
    if decoy is None:
        decoy = _DECOYS[id(c)] = BodyPose(DECOY_BODY, *to_system(c, DECOY_POSITION_NED_M, DECOY_QUAT_WXYZ), True)
    return decoy


def bodies_of(frame: MocapFrame, body_name: str, c: np.ndarray) -> list[BodyPose]:
    """The decoy and the vehicle, in the system's axes."""
    return [_decoy(c), BodyPose(body_name, *to_system(c, frame.position_ned_m, frame.quat_wxyz), frame.tracking_valid)]


def bodies_of_frames(frames: Sequence[MocapFrame | None], body_names: Sequence[str], c: np.ndarray) -> list[BodyPose]:
    """The decoy and every vehicle (None: not tracked this frame), in the system's axes."""
    bodies = [_decoy(c)]
    for frame, name in zip(frames, body_names):
        if frame is None:
            bodies.append(BodyPose(name, np.zeros(3), np.eye(3), (0.0, 0.0, 0.0, 1.0), False))
        else:
            bodies.append(BodyPose(name, *to_system(c, frame.position_ned_m, frame.quat_wxyz), frame.tracking_valid))
    return bodies


def _names(body_name: str | Sequence[str]) -> list[str]:
    return [body_name] if isinstance(body_name, str) else list(body_name)


def _first(frames: Sequence[MocapFrame | None]) -> MocapFrame:
    return next(f for f in frames if f is not None)


# =================================================================================================
# Qualisys QTM RT protocol
# =================================================================================================
QTM_HEADER = struct.Struct("<II")
QTM_ERROR, QTM_COMMAND, QTM_XML, QTM_DATA, QTM_NO_MORE_DATA, QTM_EVENT = 0, 1, 2, 3, 4, 6
QTM_DATA_HEADER = struct.Struct("<qII")
QTM_COMPONENT = struct.Struct("<II")
QTM_6D_HEADER = struct.Struct("<Ihh")
QTM_6D_BODY = struct.Struct("<12f")
QTM_COMPONENT_6D = 5
QTM_EVENT_CONNECTED = 1
QTM_MIN_VERSION, QTM_MAX_VERSION = (1, 8), (1, 25)
QTM_MAX_CLIENT_BUFFER = 1 << 20  # a client this far behind loses frames, as a real QTM drops them


def qtm_packet(kind: int, payload: bytes) -> bytes:
    return QTM_HEADER.pack(QTM_HEADER.size + len(payload), kind) + payload


def qtm_string(kind: int, text: str) -> bytes:
    return qtm_packet(kind, text.encode() + b"\0")


def qtm_6d_packet(timestamp_us: int, frame_number: int, bodies: list[BodyPose]) -> bytes:
    body_data = b"".join(
        QTM_6D_BODY.pack(*(b.position_m * 1000.0), *b.r_body_to_world.flatten(order="F")) if b.tracked
        else QTM_6D_BODY.pack(*([math.nan] * 12)) for b in bodies)
    component = QTM_6D_HEADER.pack(len(bodies), 0, 0) + body_data
    data = QTM_DATA_HEADER.pack(timestamp_us, frame_number & 0xFFFFFFFF, 1) \
        + QTM_COMPONENT.pack(QTM_COMPONENT.size + len(component), QTM_COMPONENT_6D) + component
    return qtm_packet(QTM_DATA, data)


def qtm_parameters_xml(version: tuple[int, int], names: list[str], rate_hz: float, sections: set[str]) -> str:
    tag = f"QTM_Parameters_Ver_{version[0]}.{version[1]}"
    parts = [f"<{tag}>"]
    if sections & {"all", "general"}:
        parts.append(f"<General><Frequency>{rate_hz:g}</Frequency><Capture_Time>0</Capture_Time>"
                     "<Start_On_External_Trigger>False</Start_On_External_Trigger></General>")
    if sections & {"all", "6d"}:
        bodies = []
        for i, name in enumerate(names):
            points = "".join(f'<Point X="{x:g}" Y="{y:g}" Z="{z:g}" Virtual="0" PhysicalId="{k}" Name="{name}_{k}"/>'
                             for k, (x, y, z) in enumerate(((60, 0, 10), (-60, 0, 10), (0, 60, 10), (0, -45, 30))))
            if version >= (1, 21):
                bodies.append(f"<Body><Name>{name}</Name><Enabled>true</Enabled><Color R=\"{255 * (i % 2)}\" G=\"0\" "
                              f"B=\"{255 * ((i + 1) % 2)}\"/><MaximumResidual>10</MaximumResidual>"
                              "<MinimumMarkersInBody>3</MinimumMarkersInBody><BoneLengthTolerance>5</BoneLengthTolerance>"
                              f"<Filter Preset=\"No filter\"/><Points>{points}</Points><Data_origin>0</Data_origin>"
                              "<Data_orientation>0</Data_orientation></Body>")
            else:
                bodies.append(f"<Body><Name>{name}</Name><RGBColor>255</RGBColor>{points}</Body>")
        count = f"<Bodies>{len(names)}</Bodies>" if version < (1, 21) else ""
        parts.append(f"<The_6D>{count}{''.join(bodies)}<Euler><First>X</First><Second>Y</Second><Third>Z</Third>"
                     "<Define>Rotated</Define></Euler></The_6D>")
    parts.append(f"</{tag}>")
    return "".join(parts)


class _QtmSession(asyncio.Protocol):
    def __init__(self, server: QualisysServer):
        self.server = server
        self.transport: asyncio.Transport | None = None
        self.version = QTM_MAX_VERSION
        self.divisor: int | None = None  # streaming 6D every `divisor` frames; None = not streaming
        self._buffer = b""

    def connection_made(self, transport) -> None:
        self.transport = transport
        self.server.sessions.add(self)
        self.server.stats["connections"] += 1
        transport.write(qtm_string(QTM_COMMAND, "QTM RT Interface connected"))

    def connection_lost(self, exc) -> None:
        self.server.sessions.discard(self)

    def data_received(self, data: bytes) -> None:
        self._buffer += data
        while len(self._buffer) >= QTM_HEADER.size:
            size, kind = QTM_HEADER.unpack_from(self._buffer)
            if size < QTM_HEADER.size or size > 1 << 16:
                self.server.stats["bad_packets"] += 1
                self.transport.close()
                return
            if len(self._buffer) < size:
                return
            payload, self._buffer = self._buffer[QTM_HEADER.size:size], self._buffer[size:]
            if kind == QTM_COMMAND:
                self._command(payload.rstrip(b"\0").decode("utf-8", "replace").strip())
            elif kind == QTM_XML:
                self._send(qtm_string(QTM_ERROR, "Setting parameters is not supported by sim-vehicle"))
            else:
                self.server.stats["bad_packets"] += 1

    def _send(self, packet: bytes) -> None:
        if self.transport is not None and not self.transport.is_closing():
            self.transport.write(packet)

    def _command(self, text: str) -> None:
        self.server.stats["commands"] += 1
        words = text.split()
        cmd = words[0].lower() if words else ""
        args = [w.lower() for w in words[1:]]
        if cmd == "version":
            try:
                major, minor = (int(v) for v in args[0].split("."))
            except (IndexError, ValueError):
                major = minor = -1
            if QTM_MIN_VERSION <= (major, minor) <= QTM_MAX_VERSION:
                self.version = (major, minor)
                self._send(qtm_string(QTM_COMMAND, f"Version set to {major}.{minor}"))
            else:
                self._send(qtm_string(QTM_ERROR, "Version NOT supported"))
        elif cmd == "qtmversion":
            self._send(qtm_string(QTM_COMMAND, "QTM Version is 2024.2 (sim-vehicle)"))
        elif cmd == "byteorder":
            self._send(qtm_string(QTM_COMMAND, "Byte order is little endian"))
        elif cmd == "getstate":
            self._send(qtm_packet(QTM_EVENT, bytes([QTM_EVENT_CONNECTED])))
        elif cmd == "getparameters":
            sections = set(args) or {"all"}
            self._send(qtm_string(QTM_XML, qtm_parameters_xml(self.version, self.server.body_names,
                                                              self.server.rate_hz, sections)))
        elif cmd == "streamframes":
            self._stream(args)
        elif cmd == "getcurrentframe":
            if args != ["6d"]:
                self._send(qtm_string(QTM_ERROR, "sim-vehicle serves the 6D component only"))
            elif self.server.last_packet is None:
                self._send(qtm_packet(QTM_NO_MORE_DATA, b""))
            else:
                self._send(self.server.last_packet)
        elif cmd == "takecontrol":
            self._send(qtm_string(QTM_COMMAND, "You are now master"))
        elif cmd == "releasecontrol":
            self._send(qtm_string(QTM_COMMAND, "You are now a regular client"))
        else:
            self._send(qtm_string(QTM_ERROR, "Parse error"))

    def _stream(self, args: list[str]) -> None:
        if args[:1] == ["stop"]:
            self.divisor = None
            return
        if not args:
            self._send(qtm_string(QTM_ERROR, "Parse error"))
            return
        rate, components = args[0], args[1:]
        if components != ["6d"]:
            self._send(qtm_string(QTM_ERROR, "sim-vehicle serves the 6D component only"))
            return
        try:
            if rate == "allframes":
                divisor = 1
            elif rate.startswith("frequencydivisor:"):
                divisor = max(int(rate.partition(":")[2]), 1)
            elif rate.startswith("frequency:"):
                divisor = max(round(self.server.rate_hz / float(rate.partition(":")[2])), 1)
            else:
                raise ValueError(rate)
        except ValueError:
            self._send(qtm_string(QTM_ERROR, "Parse error"))
            return
        self.divisor = divisor


class QualisysServer:
    """A QTM RT server of the simulated vehicle's pose (see the module docstring)."""

    KIND, SCHEME = "qualisys", "tcp"

    def __init__(self, host: str, port: int, body_name: str | Sequence[str], rate_hz: float):
        self.host, self.port = host, port
        self.vehicle_bodies = _names(body_name)
        self.body_names = [DECOY_BODY, *self.vehicle_bodies]
        self.body_name = self.vehicle_bodies[0]
        self.rate_hz = rate_hz
        self.sessions: set[_QtmSession] = set()
        self.last_packet: bytes | None = None
        self.stats = {"connections": 0, "commands": 0, "bad_packets": 0, "frames_sent": 0, "frames_dropped": 0}
        self._server: asyncio.AbstractServer | None = None

    @property
    def address(self) -> tuple[str, int]:
        return self._server.sockets[0].getsockname()[:2]

    async def start(self, sim_clock: Callable[[], float] | None = None) -> None:
        loop = asyncio.get_running_loop()
        self._server = await loop.create_server(lambda: _QtmSession(self), self.host, self.port, reuse_address=True)

    async def stop(self) -> None:
        if self._server is not None:
            self._server.close()
            for session in list(self.sessions):
                if session.transport is not None:
                    session.transport.close()
            await self._server.wait_closed()
            self._server = None

    def publish(self, frame: MocapFrame) -> None:
        """One vehicle's frame (the first body)."""
        self.publish_frames([frame])

    def publish_frames(self, frames: Sequence[MocapFrame | None]) -> None:
        """One frame of every vehicle body, captured at one instant (None: not tracked)."""
        first = _first(frames)
        packet = qtm_6d_packet(round(first.capture_t_s * 1e6), first.sequence,
                               bodies_of_frames(frames, self.vehicle_bodies, Z_UP_IN_NED))
        self.last_packet = packet
        frame = first
        for session in self.sessions:
            if session.divisor is None or frame.sequence % session.divisor:
                continue
            transport = session.transport
            if transport is None or transport.is_closing():
                continue
            if transport.get_write_buffer_size() > QTM_MAX_CLIENT_BUFFER:
                self.stats["frames_dropped"] += 1
                continue
            transport.write(packet)
            self.stats["frames_sent"] += 1


# =================================================================================================
# OptiTrack NatNet 3.1
# =================================================================================================
NAT_CONNECT, NAT_SERVERINFO, NAT_REQUEST, NAT_RESPONSE = 0, 1, 2, 3
NAT_REQUEST_MODELDEF, NAT_MODELDEF, NAT_REQUEST_FRAMEOFDATA, NAT_FRAMEOFDATA = 4, 5, 6, 7
NAT_MESSAGESTRING, NAT_DISCONNECT, NAT_KEEPALIVE, NAT_UNRECOGNIZED_REQUEST = 8, 9, 10, 100
NATNET_VERSION = (3, 1, 0, 0)
MOTIVE_VERSION = (2, 3, 0, 0)
CLOCK_HZ = 10_000_000  # Motive's high-resolution clock (QueryPerformanceCounter on Windows)
NAT_HEADER = struct.Struct("<HH")
NAT_RIGID_BODY = struct.Struct("<I3f4ffH")
NAT_SUFFIX = struct.Struct("<IIdQQQH")
CLIENT_TIMEOUT_S = 10.0  # a unicast client not heard from for this long is dropped
MAX_CLIENTS = 16
MULTICAST_TTL = 1


def nat_packet(message: int, payload: bytes) -> bytes:
    return NAT_HEADER.pack(message, len(payload)) + payload


def natnet_server_info(data_port: int, multicast_group: str | None) -> bytes:
    name = b"Motive (sim-vehicle)".ljust(256, b"\0")
    group = socket.inet_aton(multicast_group) if multicast_group else bytes(4)
    payload = name + bytes(MOTIVE_VERSION) + bytes(NATNET_VERSION) + struct.pack(
        "<QHB", CLOCK_HZ, data_port, 1 if multicast_group else 0) + group
    return nat_packet(NAT_SERVERINFO, payload)


def natnet_modeldef(names: list[str]) -> bytes:
    parts = [struct.pack("<I", len(names))]
    for i, name in enumerate(names):
        markers = ((0.06, 0.01, 0.0), (-0.06, 0.01, 0.0), (0.0, 0.01, 0.06), (0.0, 0.03, -0.045))
        parts.append(struct.pack("<I", 1) + name.encode() + b"\0" + struct.pack("<Ii3f", i + 1, -1, 0.0, 0.0, 0.0)
                     + struct.pack("<I", len(markers)) + b"".join(struct.pack("<3f", *m) for m in markers)
                     + struct.pack(f"<{len(markers)}i", *([0] * len(markers))))
    return nat_packet(NAT_MODELDEF, b"".join(parts))


def natnet_frame(frame_number: int, bodies: list[BodyPose], timestamp_s: float, mid_ticks: int, received_ticks: int,
                 transmit_ticks: int) -> bytes:
    parts = [struct.pack("<III", frame_number & 0xFFFFFFFF, 0, 0)]  # frame, marker sets, unlabeled markers
    parts.append(struct.pack("<I", len(bodies)))
    for i, b in enumerate(bodies):
        if b.tracked:
            parts.append(NAT_RIGID_BODY.pack(i + 1, *b.position_m, *b.quat_xyzw, 0.0002, 0x01))
        else:
            parts.append(NAT_RIGID_BODY.pack(i + 1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0x00))
    parts.append(struct.pack("<IIII", 0, 0, 0, 0))  # skeletons, labeled markers, force plates, devices
    parts.append(NAT_SUFFIX.pack(0, 0, timestamp_s, mid_ticks, received_ticks, transmit_ticks, 0))
    parts.append(struct.pack("<i", 0))  # end of data
    return nat_packet(NAT_FRAMEOFDATA, b"".join(parts))


class NatNetServer(asyncio.DatagramProtocol):
    """A NatNet 3.1 server of the simulated vehicle's pose (see the module docstring)."""

    KIND, SCHEME = "natnet", "udp"

    def __init__(self, host: str, port: int, body_name: str | Sequence[str], multicast_group: str | None = None):
        self.host, self.port = host, port
        self.vehicle_bodies = _names(body_name)
        self.body_names = [DECOY_BODY, *self.vehicle_bodies]
        self.body_name = self.vehicle_bodies[0]
        self.multicast_group = multicast_group or None
        self.clients: dict[tuple[str, int], float] = {}
        self.stats = {"requests": 0, "foreign_packets": 0, "frames_sent": 0, "send_errors": 0}
        self.last_frame: bytes | None = None
        self._transport: asyncio.DatagramTransport | None = None
        self._multicast_sock: socket.socket | None = None
        self._sim_clock: Callable[[], float] | None = None

    @property
    def address(self) -> tuple[str, int]:
        return self._transport.get_extra_info("sockname")[:2]

    @property
    def data_port(self) -> int:
        return self.address[1] + 1

    async def start(self, sim_clock: Callable[[], float] | None = None) -> None:
        self._sim_clock = sim_clock
        loop = asyncio.get_running_loop()
        self._transport, _ = await loop.create_datagram_endpoint(lambda: self, local_addr=(self.host, self.port))
        if self.multicast_group:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
            s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, MULTICAST_TTL)
            s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            if self.host not in ("", "0.0.0.0"):
                s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(self.host))
            s.setblocking(False)
            self._multicast_sock = s

    async def stop(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        if self._multicast_sock is not None:
            self._multicast_sock.close()
            self._multicast_sock = None

    def datagram_received(self, data: bytes, addr) -> None:
        if len(data) < NAT_HEADER.size:
            self.stats["foreign_packets"] += 1
            return
        message, size = NAT_HEADER.unpack_from(data)
        if size != len(data) - NAT_HEADER.size or message > NAT_UNRECOGNIZED_REQUEST:
            self.stats["foreign_packets"] += 1  # not NatNet (e.g. the sim's own mocap datagrams)
            return
        self.stats["requests"] += 1
        now = time.monotonic()
        if addr in self.clients or len(self.clients) < MAX_CLIENTS:
            self.clients[addr] = now
        if message == NAT_CONNECT:
            self._reply(natnet_server_info(self.data_port, self.multicast_group), addr)
        elif message == NAT_REQUEST_MODELDEF:
            self._reply(natnet_modeldef(self.body_names), addr)
        elif message == NAT_REQUEST_FRAMEOFDATA:
            if self.last_frame is not None:
                self._reply(self.last_frame, addr)
        elif message == NAT_REQUEST:
            self._reply(nat_packet(NAT_RESPONSE, struct.pack("<i", 0)), addr)
        elif message == NAT_DISCONNECT:
            self.clients.pop(addr, None)
        elif message != NAT_KEEPALIVE:
            self._reply(nat_packet(NAT_UNRECOGNIZED_REQUEST, b""), addr)

    def _reply(self, packet: bytes, addr) -> None:
        if self._transport is not None:
            self._transport.sendto(packet, addr)

    def publish(self, frame: MocapFrame) -> None:
        """One vehicle's frame (the first body)."""
        self.publish_frames([frame])

    def publish_frames(self, frames: Sequence[MocapFrame | None]) -> None:
        """One frame of every vehicle body, captured at one instant (None: not tracked)."""
        frame = _first(frames)
        sent_s = self._sim_clock() if self._sim_clock is not None else frame.send_t_s
        mid = round(frame.capture_t_s * CLOCK_HZ)
        transmit = max(round(sent_s * CLOCK_HZ), mid)
        packet = natnet_frame(frame.sequence, bodies_of_frames(frames, self.vehicle_bodies, Y_UP_IN_NED),
                              frame.capture_t_s, mid, (mid + transmit) // 2, transmit)
        self.last_frame = packet
        if self._transport is None:
            return
        now = time.monotonic()
        for addr, seen in list(self.clients.items()):
            if now - seen > CLIENT_TIMEOUT_S:
                del self.clients[addr]
            elif self._multicast_sock is None:  # multicast: frames go to the group only, as Motive's do
                self._transport.sendto(packet, addr)
                self.stats["frames_sent"] += 1
        if self._multicast_sock is not None:
            try:
                self._multicast_sock.sendto(packet, (self.multicast_group, self.data_port))
                self.stats["frames_sent"] += 1
            except OSError:
                self.stats["send_errors"] += 1

    def error_received(self, exc) -> None:
        self.stats["send_errors"] += 1
