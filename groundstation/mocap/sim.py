"""Adapter for the simulated vehicle's pose stream (wire format: docs/sim_mocap_protocol.md).

The stream is already world NED / body FRD, so the frame conversion is the identity; its capture
time is UNIX time, converted here to the monotonic clock.
"""

from __future__ import annotations

import asyncio
import math
import socket
import struct
import time
from typing import Callable, Sequence

import numpy as np

from groundstation import rxtime
from groundstation.mocap.base import MocapStats, PoseQueue, body_names, split_address
from groundstation.types import Pose

HEADER = struct.Struct("<4sBBHIId3d4d")
MAGIC, VERSION = b"GSMC", 1
MAX_DATAGRAMS_PER_WAKEUP = 256  # a fleet's frame is one datagram per body
RCVBUF_BYTES = 1 << 20
# The capture times come on the UNIX clock and are mapped onto the monotonic one by their offset.
# Read anew for every datagram, that offset jitters by a few hundred ns, and so would every interval
# between two poses: held while it stays within this, the intervals are the sender's exactly (the
# estimator then finds what it computed for an interval in its cache). NTP slews the UNIX clock by
# at most 0.5 ms/s, so the offset is renewed within ~0.1 s of any slew, at once after a step.
CLOCK_OFFSET_HOLD_S = 50e-6
# A datagram a parent daemon relayed to its worker (workers.MocapRelay) ends with when the parent's
# socket received it, so that the tick latency still starts at the first socket.
RELAY_TRAILER = struct.Struct("<4sd")
RELAY_MAGIC = b"GSRL"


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


class SimMocap:
    """Listens on `address` for the bodies named (one, or a fleet's: see mocap.demux).

    Each datagram's arrival is the kernel's receive timestamp (groundstation/rxtime.py), so the time a
    frame waits in the socket while the loop is busy counts as latency, as it should.
    """

    forwards_as_vision = True

    def __init__(self, address: str, bodies: str | Sequence[str], relayed: bool = False):
        self.bind = split_address(address, "0.0.0.0")
        self.relayed = relayed  # datagrams carry the parent's arrival time (RELAY_TRAILER)
        self.body_names = body_names(bodies)
        self._wanted = frozenset(self.body_names)
        self.stats = MocapStats()
        self._queue = PoseQueue(len(self.body_names))
        self._sock: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._last_seq: dict[str, int] = {}
        self._consumer: Callable[[Pose], None] | None = None
        self._offset_s: float | None = None  # monotonic − UNIX time, held (CLOCK_OFFSET_HOLD_S)

    def set_consumer(self, consumer: Callable[[Pose], None] | None) -> None:
        """Hand the poses to `consumer` from the socket callback, once the wake-up's datagrams are
        read (the same newest-wins poses the async iterator gives), instead of through the iterator:
        no queue hop and task switch per pose (~10 µs and a little latency); None: back to the iterator."""
        self._consumer = consumer

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
            rxtime.enable(sock)  # else: arrival = when read
            sock.bind(self.bind)
        except OSError:
            sock.close()
            raise
        sock.setblocking(False)
        self._sock = sock
        self._loop.add_reader(sock.fileno(), self._on_readable)

    def close(self) -> None:
        if self._sock is not None:
            self._loop.remove_reader(self._sock.fileno())
            self._sock.close()
            self._sock = None

    def _on_readable(self) -> None:
        self._read_datagrams()
        while self._consumer is not None:  # re-read: a consumer that fails detaches itself
            pose = self._queue.take()
            if pose is None:
                break
            self._consumer(pose)

    def _read_datagrams(self) -> None:
        for _ in range(MAX_DATAGRAMS_PER_WAKEUP):
            try:
                data, ancdata, _, _ = self._sock.recvmsg(2048, rxtime.ANCILLARY_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.stats.bad_packets += 1
                return
            mono, unix = time.monotonic(), time.time()
            offset = self._offset_s
            if offset is None or abs(mono - unix - offset) > CLOCK_OFFSET_HOLD_S:
                offset = self._offset_s = mono - unix
            arrival_unix = rxtime.arrival_unix_s(ancdata, unix)
            if self.relayed and len(data) >= RELAY_TRAILER.size:
                magic, first_arrival = RELAY_TRAILER.unpack_from(data, len(data) - RELAY_TRAILER.size)
                if magic == RELAY_MAGIC:
                    data, arrival_unix = data[:-RELAY_TRAILER.size], min(first_arrival, arrival_unix)
            self.datagram_received(data, arrival_unix + offset, arrival_unix)

    def datagram_received(self, data: bytes, arrival_s: float, arrival_unix_s: float) -> None:
        """One datagram that arrived at `arrival_s` (monotonic) = `arrival_unix_s` (UNIX time); its
        capture time is mapped with the same offset (`arrival_s − arrival_unix_s`)."""
        try:
            name, seq, t_unix, valid, pos, q = parse(data)
        except (ValueError, UnicodeDecodeError, struct.error):
            self.stats.bad_packets += 1
            return
        if name not in self._wanted:
            self.stats.other_bodies += 1
            return
        if not valid:
            self.stats.tracking_lost += 1
            return
        last = self._last_seq.get(name)
        if last is not None and seq > last + 1:
            self.stats.dropped += seq - last - 1
        self._last_seq[name] = seq
        latency = arrival_unix_s - t_unix
        self.stats.record(arrival_s, latency)
        self._queue.put(Pose(t_unix + (arrival_s - arrival_unix_s), pos, q, name, arrival_s))

    def __aiter__(self):
        return self

    async def __anext__(self) -> Pose:
        return await self._queue.get()
