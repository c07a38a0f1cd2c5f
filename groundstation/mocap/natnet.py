"""OptiTrack Motive through the `natnet` client (NatNet over UDP: command port, data port).

The client runs its own receive threads; each frame is handed to the event loop with its arrival
time. Rigid bodies come as a position in m and a quaternion (qx, qy, qz, qw) in Motive's world, Y up
by default (x, y up, z): converted to world NED / body FRD here, once (`[mocap] up_axis` if Motive
streams Z up). Frames carry only body ids; the name → id map comes from the model definitions
(NAT_REQUEST_MODELDEF), asked for again whenever Motive says its tracked models changed.

Timestamps: NatNet ≥ 3 stamps each frame with the camera mid-exposure and transmit times on Motive's
high-resolution clock. Its rate is measured from those stamps against the frame timestamp (s);
`transmit − mid-exposure` is the latency inside Motive. The transmit stamps are mapped onto our
clock by `RemoteClock` (the fastest frame's network transit, well under a millisecond on a wired
LAN, taken as 0), and the capture time is that minus Motive's latency: the arrival time, which the
client's receive thread measures only when it gets the GIL, does not enter it.

Unicast (`[mocap] natnet_multicast_group = ""`): the client's command socket receives the frames.
Multicast: the data socket joins the group on `natnet_local_address`, port COMMAND_PORT + 1.
"""

from __future__ import annotations

import asyncio
import struct
import time
from typing import Sequence

import numpy as np
from natnet import NatNetClient
from natnet.packet_buffer import PacketBuffer

from groundstation import frames
from groundstation.config import ConfigError
from groundstation.mocap.base import MocapStats, PoseQueue, body_names, split_address
from groundstation.mocap.clock import FrameTracker, RemoteClock
from groundstation.types import Pose

DEFAULT_COMMAND_PORT = 1510
CONNECT_TIMEOUT_S = 5.0
MODELDEF_TIMEOUT_S = 3.0
MODELDEF_RETRY_S = 0.5
CLOCK_MIN_SPAN_S = 0.5  # frame-timestamp span before the high-resolution clock's rate is trusted
FRAME_OF_DATA, MODELDEF = 7, 5


def to_ned(position_m, quat_xyzw, up_axis: str = "y") -> tuple[np.ndarray, np.ndarray]:
    """One NatNet rigid body (m, quaternion x, y, z, w) as (position NED m, q FRD→NED)."""
    x, y, z, w = (float(v) for v in quat_xyzw)
    c = frames.Z_UP_TO_NED if up_axis == "z" else frames.Y_UP_TO_NED
    return frames.mocap_to_ned(c, np.asarray(position_m, float), np.array([w, x, y, z]))


class _TickClock:
    """Rate of Motive's high-resolution clock, from mid-exposure stamps against frame timestamps."""

    def __init__(self):
        self._first: tuple[float, int] | None = None
        self.ticks_per_s: float | None = None

    def update(self, timestamp_s: float, ticks: int) -> None:
        if self._first is None or timestamp_s < self._first[0] or ticks < self._first[1]:
            self._first = (timestamp_s, ticks)  # first frame, or Motive restarted its clock
            self.ticks_per_s = None
            return
        span = timestamp_s - self._first[0]
        if span >= CLOCK_MIN_SPAN_S:
            self.ticks_per_s = (ticks - self._first[1]) / span


class NatNetMocap:
    """Adapter for a NatNet server (Motive); `address` is HOST[:COMMAND_PORT]."""

    forwards_as_vision = True

    def __init__(self, address: str, bodies: str | Sequence[str], up_axis: str = "auto",
                 local_address: str = "0.0.0.0", multicast_group: str = ""):
        self.host, self.command_port = split_address(address, "127.0.0.1", DEFAULT_COMMAND_PORT)
        self.body_names = body_names(bodies)
        self.up_axis = "y" if up_axis == "auto" else up_axis
        self.multicast_group = multicast_group
        self.stats = MocapStats()
        self._frames = FrameTracker(self.stats)
        self._ticks = _TickClock()
        self.clock = RemoteClock(min_latency_s=0.0)
        self._queue = PoseQueue(len(self.body_names))
        self._loop: asyncio.AbstractEventLoop | None = None
        self._ids: dict[str, int] = {}
        self._have_models = asyncio.Event()
        self._last_modeldef_request = -float("inf")
        self.client = NatNetClient(server_ip_address=self.host, local_ip_address=local_address,
                                   multicast_address=multicast_group or "239.255.42.99",
                                   command_port=self.command_port, data_port=self.command_port + 1,
                                   use_multicast=bool(multicast_group))
        # The client parses in its receive threads: an exception there ends the thread (and its
        # warnings go to stdout). Check each packet's framing first and count what is not NatNet.
        self._process = self.client._NatNetClient__process_message
        self.client._NatNetClient__process_message = self._guarded_process
        self.client.on_data_frame_received_event.handlers.append(self._on_frame_thread)
        self.client.on_data_description_received_event.handlers.append(self._on_models_thread)

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        try:
            await self._loop.run_in_executor(None, self.client.connect, CONNECT_TIMEOUT_S)
        except TimeoutError:
            raise TimeoutError(f"no NatNet server answered at {self.host}:{self.command_port}") from None
        self.client.run_async()
        deadline = time.monotonic() + MODELDEF_TIMEOUT_S
        while missing := [name for name in self.body_names if name not in self._ids]:
            self._request_models()
            try:
                await asyncio.wait_for(self._have_models.wait(), MODELDEF_RETRY_S)
            except asyncio.TimeoutError:
                pass
            self._have_models.clear()
            if time.monotonic() > deadline:
                self.close()
                raise ConfigError(f"[mocap] body_name = {missing[0]!r}: the NatNet server at {self.host}:"
                                  f"{self.command_port} has no rigid body of that name "
                                  f"(it has: {', '.join(sorted(self._ids)) or 'none'})")

    def close(self) -> None:
        self.client.shutdown()

    def _request_models(self) -> None:
        now = time.monotonic()
        if now - self._last_modeldef_request >= MODELDEF_RETRY_S and self.client.connected:
            self._last_modeldef_request = now
            self.client.request_modeldef()

    # ---- the client's threads ---------------------------------------------------------------
    def _guarded_process(self, buffer: PacketBuffer) -> None:
        data = buffer.data
        ok = len(data) >= 4 and struct.unpack_from("<H", data, 2)[0] == len(data) - 4
        if ok and self.client.protocol_version is None and struct.unpack_from("<H", data, 0)[0] != 1:
            ok = False  # anything before the server info cannot be parsed yet
        if ok:
            try:
                self._process(buffer)
                return
            except (struct.error, ValueError, IndexError, UnicodeDecodeError, TypeError):
                pass
        self._call(self._bad_packet)

    def _on_frame_thread(self, frame) -> None:
        self._call(self._on_frame, frame, time.monotonic())

    def _on_models_thread(self, descriptions) -> None:
        ids = {rb.name: rb.id_num for rb in descriptions.rigid_bodies if rb.name is not None}
        self._call(self._on_models, ids)

    def _call(self, fn, *args) -> None:
        loop = self._loop
        if loop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(fn, *args)

    # ---- the event loop ---------------------------------------------------------------------
    def _bad_packet(self) -> None:
        self.stats.bad_packets += 1

    def _on_models(self, ids: dict[str, int]) -> None:
        self._ids = ids
        self._have_models.set()

    def _on_frame(self, frame, arrival_s: float) -> None:
        suffix = frame.suffix
        if suffix.tracked_models_changed:
            self._request_models()
        if not self._frames.frame(frame.prefix.frame_number):
            return
        wanted = {self._ids[name]: name for name in self.body_names if name in self._ids}
        if len(wanted) < len(self.body_names):  # frames from before the model definitions arrived (or a renamed body)
            self._request_models()
            return
        found = {}
        for rb in frame.rigid_bodies:
            if rb.id_num in wanted:
                found[wanted[rb.id_num]] = rb
            else:
                self.stats.other_bodies += 1
        t_capture, latency = arrival_s, None
        if suffix.stamp_camera_mid_exposure is not None:
            self._ticks.update(suffix.timestamp, suffix.stamp_camera_mid_exposure)
            rate = self._ticks.ticks_per_s
            if rate:
                mid_s, transmit_s = suffix.stamp_camera_mid_exposure / rate, suffix.stamp_transmit / rate
                # Motive's clock mapped onto ours at the transmit stamp (the fastest frame's transit
                # taken as 0), so a late wake-up of the receive thread does not shift the capture time
                t_capture = self.clock.to_local(transmit_s, arrival_s) - max(transmit_s - mid_s, 0.0)
                latency = arrival_s - t_capture
        for name in self.body_names:
            body = found.get(name)
            tracked = body is not None and body.tracking_valid is not False
            self._frames.tracking(tracked, name)
            if not tracked:
                continue
            p, q = to_ned(body.pos, body.rot, self.up_axis)
            self.stats.record(arrival_s, latency)
            self._queue.put(Pose(t_capture, p, q, name, arrival_s))

    def __aiter__(self):
        return self

    async def __anext__(self) -> Pose:
        return await self._queue.get()
