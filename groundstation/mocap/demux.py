"""One mocap adapter shared by a fleet: each vehicle reads its own body through a `BodyView`.

A motion-capture system streams every rigid body from one socket; the demultiplexer runs one
adapter for all the fleet's bodies and hands each pose to the view of its body. A view is itself a
`MocapAdapter` (start, async iteration, stats, close), so the runtime of each vehicle does not know
it shares the stream. When the adapter can call a consumer from its socket callback
(`set_consumer`, as `SimMocap` does), poses go straight through to each vehicle's runtime, with no
queue or task switch per pose; otherwise one task pumps the adapter's iterator. Per-body stats (rate, latency) are the view's; what belongs to the stream
(malformed packets, foreign bodies, sequence gaps) stays in the shared adapter's stats.
"""

from __future__ import annotations

import asyncio
from typing import Callable

from groundstation.mocap.base import MocapAdapter, MocapStats, PoseQueue
from groundstation.types import Pose


class MocapDemux:
    def __init__(self, adapter: MocapAdapter):
        self.adapter = adapter
        self._views: dict[str, BodyView] = {}
        self._task: asyncio.Task | None = None
        self._running = False
        self._start_lock = asyncio.Lock()
        self._open = 0

    def view(self, body: str) -> "BodyView":
        if body in self._views:
            raise ValueError(f"body {body!r} already has a reader")
        view = self._views[body] = BodyView(self, body)
        return view

    async def _start(self) -> None:
        async with self._start_lock:
            self._open += 1
            if not self._running:
                await self.adapter.start()
                self._running = True
                set_consumer = getattr(self.adapter, "set_consumer", None)
                if set_consumer is not None:
                    set_consumer(self._dispatch)
                else:
                    self._task = asyncio.create_task(self._pump())

    def _release(self) -> None:
        self._open -= 1
        if self._open <= 0 and self._running:
            self._running = False
            if self._task is not None:
                self._task.cancel()
                self._task = None
            else:
                self.adapter.set_consumer(None)
            self.adapter.close()

    def _dispatch(self, pose: Pose) -> None:
        view = self._views.get(pose.body)
        if view is not None:
            view._put(pose)

    async def _pump(self) -> None:
        async for pose in self.adapter:
            self._dispatch(pose)


class BodyView:
    """The poses of one body of a shared stream, as a MocapAdapter of its own."""

    def __init__(self, demux: MocapDemux, body: str):
        self.body = body
        self.stats = MocapStats()
        self.forwards_as_vision = getattr(demux.adapter, "forwards_as_vision", True)
        self._demux = demux
        self._queue = PoseQueue()
        self._started = False
        self._consumer: Callable[[Pose], None] | None = None

    def set_consumer(self, consumer: Callable[[Pose], None] | None) -> None:
        """Hand this body's poses to `consumer` as they arrive instead of through the iterator
        (None: back to the iterator); the consumer runs in the shared stream's callback."""
        self._consumer = consumer

    async def start(self) -> None:
        await self._demux._start()
        self._started = True

    def close(self) -> None:
        if self._started:
            self._started = False
            self._demux._release()

    def _put(self, pose: Pose) -> None:
        latency = pose.received_s - pose.t_s
        self.stats.record(pose.received_s, latency if pose.t_s != pose.received_s else None)
        if self._consumer is not None:
            self._consumer(pose)
        else:
            self._queue.put(pose)

    @property
    def shared_stats(self) -> MocapStats:
        """The stream's own counters (malformed packets, foreign bodies, gaps), for all bodies."""
        return self._demux.adapter.stats

    def __aiter__(self):
        return self

    async def __anext__(self) -> Pose:
        return await self._queue.get()

