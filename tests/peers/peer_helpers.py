"""Helpers for the real-peer tests (imported as `peer_helpers`): free loopback ports, a pump of known
mocap frames, process runners."""

from __future__ import annotations

import asyncio
import math
import socket
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from sim_bridge.mocap import MocapFrame

REPO = Path(__file__).resolve().parents[2]


def free_port(kind: int = socket.SOCK_DGRAM, pair: bool = False) -> int:
    """A free loopback port (UDP by default); with `pair`, one whose next port is free too."""
    for _ in range(50):
        with socket.socket(socket.AF_INET, kind) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if not pair:
            return port
        try:
            with socket.socket(socket.AF_INET, kind) as s:
                s.bind(("127.0.0.1", port + 1))
            return port
        except OSError:
            continue
    raise RuntimeError("no free port pair")


def true_pose(t: float) -> tuple[np.ndarray, np.ndarray]:
    """The trajectory the pump serves: NED position (m), quaternion (w, x, y, z) FRD → NED."""
    p = np.array([0.5 * math.sin(t), 0.3 * t, -1.0 - 0.1 * math.cos(2 * t)])
    x, y, z, w = Rotation.from_euler("ZYX", [0.4 * t, 0.1 * math.sin(3 * t), 0.2 * math.cos(t)]).as_quat()
    return p, np.array([w, x, y, z])


class FramePump:
    """Publishes a frame of `true_pose` every 10 ms of the sim clock to `servers`, each `latency_s`
    after its capture, like the simulated vehicle does; frame numbers in `skip` are never sent,
    frames in `lost` say the body is not tracked."""

    def __init__(self, servers, latency_s=0.005, skip=(), lost=()):
        self.servers = servers
        self.latency_s = latency_s
        self.skip, self.lost = set(skip), set(lost)
        self.t0 = time.monotonic()
        self.sent = 0

    def sim_clock(self) -> float:
        return time.monotonic() - self.t0

    async def run(self, frames: int) -> None:
        loop = asyncio.get_running_loop()
        for seq in range(frames):
            t_capture = (seq + 1) * 0.01
            await asyncio.sleep(max(t_capture - self.sim_clock(), 0.0))
            if seq in self.skip:
                continue
            p, q = true_pose(t_capture)
            frame = MocapFrame(seq, t_capture, t_capture + self.latency_s, tuple(p), tuple(q),
                               tracking_valid=seq not in self.lost)
            loop.call_later(self.latency_s, self._publish, frame)

    def _publish(self, frame: MocapFrame) -> None:
        for server in self.servers:
            server.publish(frame)
        self.sent += 1


async def collect(adapter, n: int, timeout_s: float = 10.0) -> list:
    poses = []

    async def take():
        async for pose in adapter:
            poses.append(pose)
            if len(poses) >= n:
                return

    await asyncio.wait_for(take(), timeout_s)
    return poses
