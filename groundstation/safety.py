"""Failsafe checks the control loop applies on every tick (pure, clock-injected).

- `PoseGate`: a pose is fused only if finite, a unit quaternion, fresh, and physically reachable
  from the last accepted one; every rejection is counted by reason.
- `Envelope`: the geofence box and the interaction-mode limits the admittance reference obeys; near
  a wall the reference decelerates so it stops *at* the wall (a soft stop, never a jump).
- `EstimatorWatch`: an unhealthy estimator (non-finite, covariance blown up) or innovation
  outliers lasting too long.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np

from groundstation.config import SafetyConfig
from groundstation.types import Pose

JUMP_TOLERANCE_M = 0.05  # mocap noise and marker swaps below this are not "impossible"
TRACKING_LAG_S = 0.15  # the vehicle follows a change of deceleration this late: start braking earlier
WALL_ZONE_M = 0.5  # within this of a wall a push towards it fades out, so the wall absorbs it


class PoseGate:
    def __init__(self, cfg: SafetyConfig):
        self.cfg = cfg
        self.rejected: Counter[str] = Counter()
        self._last: Pose | None = None

    def check(self, pose: Pose) -> str | None:
        """None if the pose may be fused, else the reason it is rejected (and counted)."""
        reason = self._reason(pose)
        if reason is None:
            self._last = pose
        else:
            self.rejected[reason] += 1
        return reason

    def _reason(self, pose: Pose) -> str | None:
        # plain floats: this runs on every pose, and numpy on a 3- or 4-vector costs microseconds a call
        (px, py, pz), (qw, qx, qy, qz) = _floats(pose.position_ned_m), _floats(pose.q_frd_to_ned)
        isfinite = math.isfinite
        if not (isfinite(px) and isfinite(py) and isfinite(pz) and isfinite(qw) and isfinite(qx)
                and isfinite(qy) and isfinite(qz) and isfinite(pose.t_s)):
            return "non-finite"
        if abs(math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz) - 1.0) > 1e-3:
            return "not a unit quaternion"
        if pose.received_s and pose.received_s - pose.t_s > self.cfg.max_pose_age_s:
            return "stale"
        last = self._last
        if last is not None:
            if pose.t_s <= last.t_s:
                return "out of order"
            reach = self.cfg.max_speed_m_s * (pose.t_s - last.t_s) + JUMP_TOLERANCE_M
            lx, ly, lz = _floats(last.position_ned_m)
            dx, dy, dz = px - lx, py - ly, pz - lz
            if math.sqrt(dx * dx + dy * dy + dz * dz) > reach:
                return "jump"
        return None


def _floats(v) -> list[float]:
    """A vector as Python floats (ndarray.tolist() is the fast way; anything else element-wise)."""
    return v.tolist() if type(v) is np.ndarray and v.dtype == np.float64 else [float(c) for c in v]


class Envelope:
    def __init__(self, cfg: SafetyConfig, floor_z_ned_m: float = 0.0):
        self.cfg = cfg
        self.lo = np.asarray(cfg.geofence_min_ned_m, float)
        self.hi = np.asarray(cfg.geofence_max_ned_m, float)
        self.set_floor(floor_z_ned_m)

    def set_floor(self, floor_z_ned_m: float) -> None:
        """The lowest the reference may go (NED z is down: a maximum), e.g. min height above ground."""
        self.hi = np.asarray(self.cfg.geofence_max_ned_m, float).copy()
        self.hi[2] = min(self.hi[2], floor_z_ned_m)
        self._box = (tuple(self.lo.tolist()), tuple(self.hi.tolist()))  # as floats, for the per-tick path

    def fade_push(self, position: np.ndarray, force_ned_n: np.ndarray) -> np.ndarray:
        """The admittance's input force with its component towards a near wall faded linearly to
        zero at the wall: the reference is not driven into the wall, only coasts (and is braked)."""
        f, p = _floats(force_ned_n), _floats(position)
        lo, hi = self._box
        for i in range(3):
            if f[i] > 0.0:
                f[i] *= min(max((hi[i] - p[i]) / WALL_ZONE_M, 0.0), 1.0)
            elif f[i] < 0.0:
                f[i] *= min(max((p[i] - lo[i]) / WALL_ZONE_M, 0.0), 1.0)
        return np.array(f)

    def limit(self, position: np.ndarray, velocity: np.ndarray, accel: np.ndarray,
              interacting: bool, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """The reference kept inside the box (and, interacting, within speed/accel limits).
        Returns (position, velocity, accel, touched_wall)."""
        # on lists of floats (every tick; indexing a numpy array yields numpy scalars, ~10x slower)
        p, v, a = _floats(position), _floats(velocity), _floats(accel)
        lo, hi = self._box
        if interacting:
            speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
            if speed > self.cfg.max_ref_speed_m_s:
                scale = self.cfg.max_ref_speed_m_s / speed
                v = [c * scale for c in v]
            a_norm = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
            if a_norm > self.cfg.max_ref_accel_m_s2:
                scale = self.cfg.max_ref_accel_m_s2 / a_norm
                a = [c * scale for c in a]
        touched = False
        decel = self.cfg.wall_decel_m_s2
        for i in range(3):
            # towards a wall the speed may not exceed what stops it there: v² = 2·decel·(d − lag·|v|)
            lead = TRACKING_LAG_S * abs(v[i])
            room_hi, room_lo = max(hi[i] - p[i] - lead, 0.0), max(p[i] - lo[i] - lead, 0.0)
            v_max, v_min = math.sqrt(2 * decel * room_hi), -math.sqrt(2 * decel * room_lo)
            # on (or about to cross) that curve the reference rides it, with the curve's own
            # deceleration decel·|v| / (|v| + decel·lag) as its acceleration, so the feed-forward
            # is continuous: full braking when fast, easing to zero at the wall
            ahead = v[i] + a[i] * dt_s
            if ahead > v_max or ahead < v_min:
                v[i] = min(max(v[i], v_min), v_max)
                speed = abs(v[i])
                a[i] = -math.copysign(decel * speed / (speed + decel * TRACKING_LAG_S), v[i]) if speed else 0.0
                touched = True
            if p[i] > hi[i] or p[i] < lo[i]:
                p[i] = min(max(p[i], lo[i]), hi[i])
                touched = True
        return np.array(p), np.array(v), np.array(a), touched


class EstimatorWatch:
    def __init__(self, cfg: SafetyConfig):
        self.cfg = cfg
        self._bad_since: float | None = None

    def update(self, t_s: float, healthy: bool, nis: float) -> bool:
        """True while the estimator is to be distrusted: unhealthy now, or outliers for too long."""
        if not healthy or not math.isfinite(nis):
            return True
        if nis > self.cfg.max_nis:
            if self._bad_since is None:
                self._bad_since = t_s
            return t_s - self._bad_since >= self.cfg.outlier_time_s
        self._bad_since = None
        return False
