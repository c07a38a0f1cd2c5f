"""The motion-capture adapter interface and the statistics every adapter keeps.

An adapter is an async iterator of `Pose` (world NED, body FRD → NED quaternion, capture time on
the ground station's monotonic clock). Frame conversion from the system's own frame happens inside
the adapter, in one function, and nowhere else.
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from dataclasses import dataclass, field
from typing import AsyncIterator, Protocol, Sequence

from groundstation.types import Pose


@dataclass
class MocapStats:
    frames: int = 0
    dropped: int = 0  # sequence gaps: frames the system sent that never arrived
    bad_packets: int = 0
    other_bodies: int = 0
    tracking_lost: int = 0
    skipped: dict = field(default_factory=dict)  # reason -> frames that arrived but made no pose
    _arrivals: deque = field(default_factory=lambda: deque(maxlen=200))
    _latencies: deque = field(default_factory=lambda: deque(maxlen=200))

    def record(self, arrival_s: float, latency_s: float | None) -> None:
        self.frames += 1
        self._arrivals.append(arrival_s)
        if latency_s is not None:
            self._latencies.append(latency_s)

    def skip(self, reason: str) -> None:
        self.skipped[reason] = self.skipped.get(reason, 0) + 1

    @property
    def rate_hz(self) -> float:
        a = self._arrivals
        if len(a) < 2 or time.monotonic() - a[-1] > 1.0:
            return 0.0
        return (len(a) - 1) / (a[-1] - a[0]) if a[-1] > a[0] else 0.0

    @property
    def latency_s(self) -> float | None:
        return sum(self._latencies) / len(self._latencies) if self._latencies else None

    def as_dict(self) -> dict:
        return {"frames": self.frames, "dropped": self.dropped, "bad_packets": self.bad_packets,
                "other_bodies": self.other_bodies, "tracking_lost": self.tracking_lost, "skipped": dict(self.skipped),
                "rate_hz": round(self.rate_hz, 1),
                "latency_ms": None if self.latency_s is None else round(1e3 * self.latency_s, 2)}


def split_address(address: str, default_host: str, default_port: int | None = None) -> tuple[str, int]:
    """(host, port) of a "host:port" address; a missing host or port takes the default."""
    host, sep, port = address.rpartition(":")
    if not sep:
        host, port = address, ""
    if not port:
        if default_port is None:
            raise ValueError(f"address {address!r}: expected host:port")
        port = str(default_port)
    return host or default_host, int(port)


def body_names(bodies: str | Sequence[str]) -> tuple[str, ...]:
    """The rigid bodies an adapter follows: one name, or several (a fleet, demultiplexed later)."""
    names = (bodies,) if isinstance(bodies, str) else tuple(bodies)
    if not names or len(set(names)) != len(names):
        raise ValueError(f"body names must be distinct and at least one: {names!r}")
    return names


class MocapAdapter(Protocol):
    stats: MocapStats

    async def start(self) -> None: ...

    def __aiter__(self) -> AsyncIterator[Pose]: ...

    def close(self) -> None: ...


class PoseQueue:
    """Newest-wins hand-off from a socket callback to the consumer: a late consumer gets the latest
    poses, never a backlog of stale ones (`bodies` × 4 deep when one adapter serves several bodies)."""

    def __init__(self, bodies: int = 1):
        self._queue: asyncio.Queue[Pose] = asyncio.Queue(4 * bodies)

    def put(self, pose: Pose) -> None:
        if self._queue.full():
            self._queue.get_nowait()
        self._queue.put_nowait(pose)

    async def get(self) -> Pose:
        return await self._queue.get()

    def take(self) -> Pose | None:
        """The oldest pose waiting, taken out (None if none): for a consumer called directly from the
        socket callback (see SimMocap.set_consumer), the same newest-wins poses `get` would hand out."""
        return None if self._queue.empty() else self._queue.get_nowait()
