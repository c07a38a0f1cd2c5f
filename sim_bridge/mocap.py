"""Simulated motion capture: noisy, delayed samples of the true pose, and their wire format.

A frame is captured at simulation time t (the pose true at t plus Gaussian noise) and leaves
`latency_s` later, like a real system's processing delay. The datagram layout is exactly
docs/sim_mocap_protocol.md: little-endian `<4sBBHII d 3d 4d` + UTF-8 name; position world NED (m),
quaternion (w, x, y, z) of the rotation body FRD -> world NED, capture time as UNIX seconds.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from sim_bridge.params import MocapParams

MOCAP_MAGIC = b"GSMC"
MOCAP_VERSION = 1
FLAG_TRACKING_VALID = 0x01
MOCAP_HEADER = struct.Struct("<4sBBHIId3d4d")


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
        self._next_capture_s = self.period_s
        self._sequence = 0

    def due(self, t_s: float) -> bool:
        """True when a frame should be captured at simulation time t_s."""
        return t_s + 1e-9 >= self._next_capture_s

    def capture(self, t_s: float, position_ned_m: np.ndarray, r_frd_to_ned: np.ndarray) -> MocapFrame:
        """Measure the pose true at t_s: position noise per axis, attitude noise as a small body rotation."""
        p = self.params
        position = position_ned_m + self._rng.normal(0.0, p.position_noise_m, 3)
        noise_frd = Rotation.from_rotvec(self._rng.normal(0.0, p.attitude_noise_rad, 3)).as_matrix()
        measured = Rotation.from_matrix(r_frd_to_ned @ noise_frd, assume_valid=True)
        x, y, z, w = measured.as_quat(canonical=True)
        frame = MocapFrame(
            sequence=self._sequence,
            capture_t_s=t_s,
            send_t_s=t_s + p.latency_s,
            position_ned_m=(float(position[0]), float(position[1]), float(position[2])),
            quat_wxyz=(float(w), float(x), float(y), float(z)),
        )
        self._sequence = (self._sequence + 1) % 2**32
        while self._next_capture_s <= t_s + 1e-9:
            self._next_capture_s += self.period_s
        return frame


def pack_mocap_datagram(frame: MocapFrame, capture_unix_s: float, body_name: str) -> bytes:
    """The datagram of docs/sim_mocap_protocol.md for one rigid body."""
    name = body_name.encode("utf-8")
    values = (*frame.position_ned_m, *frame.quat_wxyz, capture_unix_s)
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"non-finite mocap frame {frame}")
    flags = FLAG_TRACKING_VALID if frame.tracking_valid else 0
    header = MOCAP_HEADER.pack(
        MOCAP_MAGIC, MOCAP_VERSION, flags, len(name), frame.sequence, 0, capture_unix_s, *frame.position_ned_m, *frame.quat_wxyz
    )
    return header + name
