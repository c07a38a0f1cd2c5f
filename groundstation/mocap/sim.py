"""Adapter for the simulated vehicle's pose stream (wire format: docs/sim_mocap_protocol.md).

The stream is already world NED / body FRD, so the frame conversion is the identity; its capture
time is UNIX time, converted here to the monotonic clock.
"""

from __future__ import annotations

import asyncio
import math
import struct
import time

import numpy as np

from groundstation.mocap.base import MocapStats, PoseQueue, split_address
from groundstation.types import Pose

HEADER = struct.Struct("<4sBBHIId3d4d")
MAGIC, VERSION = b"GSMC", 1


def parse(datagram: bytes) -> tuple[str, int, float, bool, np.ndarray, np.ndarray]:
    """(body, seq, capture_unix_s, valid, position_ned_m, q_frd_to_ned); ValueError if malformed."""
    if len(datagram) < HEADER.size:
        raise ValueError("short datagram")
    magic, version, flags, name_len, seq, _, t, *vals = HEADER.unpack_from(datagram)
    if magic != MAGIC or version != VERSION:
        raise ValueError("not a sim mocap datagram")
    if len(datagram) < HEADER.size + name_len:
        raise ValueError("truncated name")
    if not all(math.isfinite(v) for v in (t, *vals)):
        raise ValueError("non-finite value")
    name = datagram[HEADER.size:HEADER.size + name_len].decode("utf-8", "strict")
    return name, seq, t, bool(flags & 1), np.array(vals[:3]), np.array(vals[3:])


class SimMocap(asyncio.DatagramProtocol):
    def __init__(self, address: str, body_name: str):
        self.bind = split_address(address, "0.0.0.0")
        self.body_name = body_name
        self.stats = MocapStats()
        self._queue = PoseQueue()
        self._transport = None
        self._last_seq: int | None = None

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self._transport, _ = await loop.create_datagram_endpoint(lambda: self, local_addr=self.bind)

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()

    def datagram_received(self, data: bytes, addr) -> None:
        now = time.monotonic()
        try:
            name, seq, t_unix, valid, pos, q = parse(data)
        except (ValueError, UnicodeDecodeError, struct.error):
            self.stats.bad_packets += 1
            return
        if name != self.body_name:
            self.stats.other_bodies += 1
            return
        if not valid:
            self.stats.tracking_lost += 1
            return
        if self._last_seq is not None and seq > self._last_seq + 1:
            self.stats.dropped += seq - self._last_seq - 1
        self._last_seq = seq
        latency = time.time() - t_unix
        self.stats.record(now, latency)
        self._queue.put(Pose(now - latency, pos, q, name, now))

    def __aiter__(self):
        return self

    async def __anext__(self) -> Pose:
        return await self._queue.get()
