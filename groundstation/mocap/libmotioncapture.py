"""Vicon, OptiTrack, Qualisys, VRPN (and a static mock) through IMRCLab's libmotioncapture.

`motioncapture.connect(type, {str: str})` and `waitForNextFrame()` block, so they run in a worker
thread of their own; each frame's rigid body is handed to the event loop with its arrival time, and
the asyncio loop never waits on the library. Bodies come by name (`rigidBodies[name]`), position in
m, rotation as a quaternion (w, x, y, z), in the system's world frame as the backend passes it on:
Z up for Vicon and Qualisys, and for OptiTrack only if Motive streams Z up (`[mocap] up_axis`).

What the Python binding does not expose is not reported: it has no frame numbers (dropped frames
stay 0) and no timestamps or latency (the capture time is the arrival time, latency None). A body
missing from a frame (the backends leave untracked bodies out) or with NaN values counts as lost.

`address` is `TYPE`, `TYPE:HOST` or `TYPE:key=value,key=value` with the backend's own keys
(hostname, port, interface_ip, port_command, ...; for `mock`: rigid_bodies=name(x,y,z,qw,qx,qy,qz)).
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from typing import Sequence

import numpy as np

from groundstation import frames
from groundstation.config import ConfigError
from groundstation.mocap.base import MocapStats, PoseQueue, body_names
from groundstation.mocap.clock import FrameTracker
from groundstation.types import Pose

CONNECT_TIMEOUT_S = 10.0


def parse_address(address: str) -> tuple[str, dict[str, str]]:
    """('vicon', {'hostname': '10.0.0.2'}) from 'vicon:10.0.0.2'; keys may be given as key=value,..."""
    kind, _, rest = address.partition(":")
    if not kind:
        raise ConfigError(f"libmotioncapture address {address!r}: expected TYPE[:HOST] or TYPE:key=value,...")
    if not rest:
        return kind, {}
    if "=" not in rest:
        return kind, {"hostname": rest}
    cfg, depth, item = {}, 0, ""
    for ch in rest + ",":  # split on commas outside parentheses (the mock's bodies contain commas)
        depth += ch == "("
        depth -= ch == ")"
        if ch == "," and depth == 0:
            key, sep, value = item.partition("=")
            if not sep or not key.strip():
                raise ConfigError(f"libmotioncapture address {address!r}: {item!r} is not key=value")
            cfg[key.strip()] = value.strip()
            item = ""
        else:
            item += ch
    return kind, cfg


def to_ned(position_m, quat_wxyz, up_axis: str = "z") -> tuple[np.ndarray, np.ndarray]:
    """One libmotioncapture rigid body (m, quaternion w, x, y, z) as (position NED m, q FRD→NED)."""
    c = frames.Y_UP_TO_NED if up_axis == "y" else frames.Z_UP_TO_NED
    return frames.mocap_to_ned(c, np.asarray(position_m, float), np.asarray(quat_wxyz, float))


class LibMotionCaptureMocap:
    forwards_as_vision = True

    def __init__(self, address: str, bodies: str | Sequence[str], up_axis: str = "auto"):
        self.kind, self.backend_cfg = parse_address(address)
        self.body_names = body_names(bodies)
        self.up_axis = "z" if up_axis == "auto" else up_axis
        self.stats = MocapStats()
        self._frames = FrameTracker(self.stats)
        self._queue = PoseQueue(len(self.body_names))
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop = threading.Event()
        self._connected = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None  # what ended the worker thread, if anything

    async def start(self) -> None:
        import motioncapture  # noqa: F401  (fail here, at start, if the wheel is missing)

        self._loop = asyncio.get_running_loop()
        self._thread = threading.Thread(target=self._worker, name=f"libmotioncapture-{self.kind}", daemon=True)
        self._thread.start()
        ready = await self._loop.run_in_executor(None, self._connected.wait, CONNECT_TIMEOUT_S)
        if self.error is not None:
            raise ConnectionError(f"libmotioncapture {self.kind!r}: {self.error}") from self.error
        if not ready:
            raise TimeoutError(f"libmotioncapture {self.kind!r} did not connect within {CONNECT_TIMEOUT_S:.0f} s")

    def close(self) -> None:
        # The worker may sit in waitForNextFrame(); it is a daemon thread and stops after that frame.
        self._stop.set()

    def _worker(self) -> None:
        import motioncapture

        try:
            mc = motioncapture.connect(self.kind, dict(self.backend_cfg))
        except Exception as exc:  # noqa: BLE001 - the backend's own error, shown at start()
            self.error = exc
            self._connected.set()
            return
        self._connected.set()
        number = 0
        while not self._stop.is_set():
            try:
                mc.waitForNextFrame()
                arrival = time.monotonic()
                found = mc.rigidBodies
                samples = []
                for name in self.body_names:
                    body = found.get(name)
                    samples.append(None if body is None else (np.array(body.position, float), (
                        body.rotation.w, body.rotation.x, body.rotation.y, body.rotation.z)))
            except Exception as exc:  # noqa: BLE001 - a lost connection ends the stream; the runtime's timeout acts
                self.error = exc
                return
            number += 1
            loop = self._loop
            if loop is None or loop.is_closed():
                return
            loop.call_soon_threadsafe(self._on_frame, number, samples, arrival)

    def _on_frame(self, number: int, samples: list, arrival_s: float) -> None:
        self._frames.frame(number)
        for name, sample in zip(self.body_names, samples):
            tracked = sample is not None and all(math.isfinite(v) for v in (*sample[0], *sample[1]))
            self._frames.tracking(tracked, name)
            if not tracked:
                continue
            p, q = to_ned(sample[0], sample[1], self.up_axis)
            self.stats.record(arrival_s, None)
            self._queue.put(Pose(arrival_s, p, q, name, arrival_s))

    def __aiter__(self):
        return self

    async def __anext__(self) -> Pose:
        return await self._queue.get()
