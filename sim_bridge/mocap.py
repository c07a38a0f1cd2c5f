"""Simulated motion capture: noisy, delayed samples of the true pose, and their wire format.

A frame is captured at simulation time t (the pose true at t plus Gaussian noise) and leaves
`latency_s` later, like a real system's processing delay. The datagram layout is exactly
docs/sim_mocap_protocol.md: little-endian `<4sBBHII d 3d 4d` + UTF-8 name; position world NED (m),
quaternion (w, x, y, z) of the rotation body FRD -> world NED, capture time as UNIX seconds.

Captures are due at k / rate_hz (k = 1, 2, ...) of simulation time, on the first physics step at or
after each instant, so the average rate is exact even when the rate does not divide the physics rate
(360 Hz on 1 kHz: intervals of 2 and 3 ms); a frame's capture time is that step's time, when its pose
was true. The noise is applied on plain floats (a quaternion product), not with scipy, because this
runs at the mocap rate for every simulated vehicle.
"""

from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass

import numpy as np

from sim_bridge.dynamics import quat_wxyz_from_matrix
from sim_bridge.params import MocapParams

MOCAP_MAGIC = b"GSMC"
MOCAP_VERSION = 1
FLAG_TRACKING_VALID = 0x01
MOCAP_HEADER = struct.Struct("<4sBBHIId3d4d")
NOISE_BLOCK_FRAMES = 256


@dataclass(frozen=True)
class MocapFrame:
    """One measured pose: world NED position (m), quaternion (w, x, y, z) body FRD -> world NED."""

    sequence: int
    capture_t_s: float
    send_t_s: float
    position_ned_m: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float]
    tracking_valid: bool = True


class MocapModel:
    """Samples the true pose at `rate_hz` with noise; each frame is due `latency_s` after capture."""

    def __init__(self, params: MocapParams) -> None:
        self.params = params
        self.period_s = 1.0 / params.rate_hz
        self._rng = np.random.default_rng(params.seed)
        # Standard normals drawn in blocks (the same stream as 3 + 3 per frame: numpy's normal(0, s)
        # is 0 + s * standard_normal), as a numpy call per frame would cost more than the frame.
        self._normals: list[float] = []
        self._normal_index = 0
        self._index = 1  # the next capture is due at _index * period_s (no accumulated rounding)
        self._next_capture_s = self.period_s
        self._sequence = 0

    @property
    def next_capture_s(self) -> float:
        """Simulation time at which the next frame is due."""
        return self._next_capture_s

    def due(self, t_s: float) -> bool:
        """True when a frame should be captured at simulation time t_s."""
        return t_s + 1e-9 >= self._next_capture_s

    def capture(self, t_s: float, position_ned_m: np.ndarray, r_frd_to_ned: np.ndarray) -> MocapFrame:
        """Measure the pose true at t_s: position noise per axis, attitude noise as a small body rotation."""
        r = [float(v) for v in np.ravel(r_frd_to_ned)]
        return self.capture_floats(t_s, [float(v) for v in position_ned_m], r)

    def capture_floats(self, t_s: float, position_ned_m, r_frd_to_ned) -> MocapFrame:
        """`capture` with the position as 3 floats and R as 9 floats, row-major."""
        p = self.params
        i = self._normal_index
        if i + 6 > len(self._normals):
            self._normals = self._rng.standard_normal(6 * NOISE_BLOCK_FRAMES).tolist()
            i = 0
        self._normal_index = i + 6
        z = self._normals
        sp, sa = p.position_noise_m, p.attitude_noise_rad
        nx, ny, nz = 0.0 + sp * z[i], 0.0 + sp * z[i + 1], 0.0 + sp * z[i + 2]
        ax, ay, az = 0.0 + sa * z[i + 3], 0.0 + sa * z[i + 4], 0.0 + sa * z[i + 5]
        # Measured attitude R exp([a]x): the true quaternion times the noise rotation's (body frame).
        w0, x0, y0, z0 = quat_wxyz_from_matrix(r_frd_to_ned)
        angle = math.sqrt(ax * ax + ay * ay + az * az)
        if angle < 1e-12:
            w1, x1, y1, z1 = 1.0, 0.5 * ax, 0.5 * ay, 0.5 * az
        else:
            k = math.sin(0.5 * angle) / angle
            w1, x1, y1, z1 = math.cos(0.5 * angle), k * ax, k * ay, k * az
        w = w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1
        x = w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1
        y = w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1
        z = w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1
        n = math.sqrt(w * w + x * x + y * y + z * z)
        if w < 0.0:
            n = -n
        frame = MocapFrame(
            sequence=self._sequence,
            capture_t_s=t_s,
            send_t_s=t_s + p.latency_s,
            position_ned_m=(position_ned_m[0] + nx, position_ned_m[1] + ny, position_ned_m[2] + nz),
            quat_wxyz=(w / n, x / n, y / n, z / n),
        )
        self._sequence = (self._sequence + 1) % 2**32
        while self._next_capture_s <= t_s + 1e-9:
            self._index += 1
            self._next_capture_s = self._index * self.period_s
        return frame


UNIX_OFFSET_HOLD_S = 50e-6  # the UNIX − monotonic offset is kept while it stays within this of a fresh read
_unix_offset_s: float | None = None


def unix_time_at(mono_s: float) -> float:
    """The UNIX time of the monotonic instant `mono_s`. The UNIX − monotonic offset is read afresh
    each call but kept while it stays within UNIX_OFFSET_HOLD_S, so frames on a regular grid keep
    exactly regular stamps (a read between two preemptions would jitter them), and a slewed UNIX
    clock (NTP, chrony, a VM's host sync; 5 ms a second for a while on the development machine,
    December 2026) is followed within that: stamped `unix0 + t` for the whole run, frames aged by
    the slew, past the ground station's 0.1 s stale-pose limit within 20 s."""
    global _unix_offset_s
    for _ in range(3):  # a pair of reads not split by a preemption
        m1 = time.monotonic()
        unix = time.time()
        m2 = time.monotonic()
        if m2 - m1 < 20e-6:
            break
    offset = unix - 0.5 * (m1 + m2)
    if _unix_offset_s is None or abs(offset - _unix_offset_s) > UNIX_OFFSET_HOLD_S:
        _unix_offset_s = offset
    return mono_s + _unix_offset_s


def pack_mocap_datagram(frame: MocapFrame, capture_unix_s: float, body_name: str) -> bytes:
    """The datagram of docs/sim_mocap_protocol.md for one rigid body."""
    name = body_name.encode("utf-8")
    x, y, z = frame.position_ned_m
    qw, qx, qy, qz = frame.quat_wxyz
    isfinite = math.isfinite
    if not (isfinite(x) and isfinite(y) and isfinite(z) and isfinite(qw) and isfinite(qx) and isfinite(qy)
            and isfinite(qz) and isfinite(capture_unix_s)):  # fmt: skip
        raise ValueError(f"non-finite mocap frame {frame}")
    flags = FLAG_TRACKING_VALID if frame.tracking_valid else 0
    header = MOCAP_HEADER.pack(MOCAP_MAGIC, MOCAP_VERSION, flags, len(name), frame.sequence, 0, capture_unix_s, x, y, z, qw, qx, qy, qz)
    return header + name
