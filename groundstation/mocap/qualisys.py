"""Qualisys QTM through the official `qtm-rt` client (asyncio, RT protocol over TCP, 6D component).

QTM streams each 6DOF body as a position in mm and a 3×3 rotation matrix (body → QTM global, nine
floats in column-major order) in its global frame, Z up (x forward, y left): converted to world NED /
body FRD here, once. A body that is not tracked comes as NaN. The body is chosen by its name in QTM's
6D settings (`getparameters 6d`), whose order is the order of the bodies in every frame.

Timestamps: a data packet carries the capture time in µs on QTM's clock; `RemoteClock` maps it onto
ours, taking `qualisys_latency_s` as the delay of the fastest frame (which no timestamp shows).
"""

from __future__ import annotations

import asyncio
import math
import struct
import time
import xml.etree.ElementTree as ET
from typing import Sequence

import numpy as np
import qtm_rt

from groundstation import frames
from groundstation.config import ConfigError
from groundstation.mocap.base import MocapStats, PoseQueue, body_names as wanted_bodies, split_address
from groundstation.mocap.clock import FrameTracker, RemoteClock
from groundstation.types import Pose

DEFAULT_PORT = 22223  # QTM's little-endian RT port (base port 22222 + 1)
RT_VERSION = "1.25"
CONNECT_TIMEOUT_S = 5.0


def body_names(parameters_xml: bytes | str) -> list[str]:
    """The 6DOF body names, in stream order, from QTM's `getparameters 6d` answer."""
    root = ET.fromstring(parameters_xml)
    names = [el.text.strip() if el.text else "" for el in root.findall(".//The_6D/Body/Name")]
    return names


def to_ned(position_mm, rotation_column_major, up_axis: str = "z") -> tuple[np.ndarray, np.ndarray]:
    """One QTM 6D body (mm, column-major rotation matrix) as (position NED m, q FRD→NED)."""
    r = np.asarray(rotation_column_major, float).reshape(3, 3).T  # column-major: element (i, j) is m[3 j + i]
    c = frames.Y_UP_TO_NED if up_axis == "y" else frames.Z_UP_TO_NED
    return frames.mocap_to_ned(c, np.asarray(position_mm, float) / 1000.0, frames.rotmat_to_quat(r))


class QualisysMocap:
    """Adapter for a QTM RT server; `address` is HOST[:PORT]."""

    forwards_as_vision = True

    def __init__(self, address: str, bodies: str | Sequence[str], latency_s: float = 0.0, up_axis: str = "z"):
        self.host, self.port = split_address(address, "127.0.0.1", DEFAULT_PORT)
        self.body_names = wanted_bodies(bodies)
        self.up_axis = "z" if up_axis == "auto" else up_axis
        self.stats = MocapStats()
        self.clock = RemoteClock(min_latency_s=latency_s)
        self._frames = FrameTracker(self.stats)
        self._queue = PoseQueue(len(self.body_names))
        self._conn: qtm_rt.QRTConnection | None = None
        self._indices: list[tuple[int, str]] = []  # (position in every frame, name) of each body followed
        self.disconnected = asyncio.Event()

    async def start(self) -> None:
        try:
            conn = await asyncio.wait_for(
                qtm_rt.connect(self.host, self.port, version=RT_VERSION, on_disconnect=self._on_disconnect,
                               timeout=CONNECT_TIMEOUT_S), CONNECT_TIMEOUT_S)
        except asyncio.TimeoutError:
            conn = None
        if conn is None:
            raise TimeoutError(f"no QTM RT server at {self.host}:{self.port} (protocol {RT_VERSION})")
        self._conn = conn
        names = body_names(await conn.get_parameters(["6d"]))
        missing = [name for name in self.body_names if name not in names]
        if missing:
            conn.disconnect()
            raise ConfigError(f"[mocap] body_name = {missing[0]!r}: QTM at {self.host}:{self.port} has no 6DOF body "
                              f"of that name (it has: {', '.join(names) or 'none'})")
        self._indices = [(names.index(name), name) for name in self.body_names]
        await conn.stream_frames(frames="allframes", components=["6d"], on_packet=self._on_packet)

    def close(self) -> None:
        if self._conn is not None and self._conn.has_transport():
            self._conn.disconnect()

    def _on_disconnect(self, exc) -> None:
        self.disconnected.set()

    def _on_packet(self, packet: qtm_rt.QRTPacket) -> None:
        now = time.monotonic()
        try:
            got = packet.get_6d()
            _, bodies = got
            samples = [(bodies[index], name) for index, name in self._indices]
        except (TypeError, IndexError, struct.error):  # no 6D component (None), too few bodies, short packet
            self.stats.bad_packets += 1
            return
        if not self._frames.frame(packet.framenumber):
            return
        self.stats.other_bodies += len(bodies) - len(samples)
        t_capture = self.clock.to_local(packet.timestamp * 1e-6, now)
        for (position, rotation), name in samples:
            values = (*position, *rotation.matrix)
            tracked = all(math.isfinite(v) for v in values)
            self._frames.tracking(tracked, name)
            if not tracked:
                continue
            p, q = to_ned(position, rotation.matrix, self.up_axis)
            self.stats.record(now, now - t_capture)
            self._queue.put(Pose(t_capture, p, q, name, now))

    def __aiter__(self):
        return self

    async def __anext__(self) -> Pose:
        return await self._queue.get()
