"""Failsafe checks the control loop applies on every tick (pure, clock-injected).

- `PoseGate`: a pose is fused only if finite, a unit quaternion, fresh, and physically reachable
  from the last accepted one; every rejection is counted by reason.
- `Envelope`: the geofence box and the interaction-mode limits the admittance reference obeys; near
  a wall the reference decelerates so it stops *at* the wall (a soft stop, never a jump).
- `EstimatorWatch`: an unhealthy estimator (non-finite, covariance blown up) or innovation
  outliers over too large a part of the last window (bursts count).
- `RunawayGuard`: an interaction stopped by what does not depend on the force estimate (the fence,
  the innovations, its length).
"""

from __future__ import annotations

import math
from collections import Counter, deque

import numpy as np

from groundstation.config import SafetyConfig
from groundstation.types import Pose

JUMP_TOLERANCE_M = 0.05  # mocap noise and marker swaps below this are not "impossible"
TRACKING_LAG_S = 0.15  # the vehicle follows a change of deceleration this late: start braking earlier
WALL_ZONE_M = 0.5  # within this of a wall a push towards it fades out, so the wall absorbs it
AT_WALL_M = 0.05  # this close to a wall the reference is at it
WALL_EPISODE_GAP_S = 1.0  # off the fence this long ends a geofence episode (the next touch is news)
MOVING_M_S = 0.05  # a reference slower than this is holding, not running away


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

    def would_reject(self, pose: Pose) -> bool:
        """check(pose) would reject it (nothing counted, nothing remembered)."""
        return self._reason(pose) is not None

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

    def at_wall(self, position: np.ndarray) -> bool:
        """The reference within AT_WALL_M of a wall of the box (where a push towards it has faded out)."""
        p = _floats(position)
        lo, hi = self._box
        return any(p[i] > hi[i] - AT_WALL_M or p[i] < lo[i] + AT_WALL_M for i in range(3))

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
    """Judges the last `outlier_window_s` of innovations, not the latest one: the estimator is
    distrusted when the time fraction of that window with NIS above `max_nis` reaches
    `outlier_fraction`. Outliers that come in short bursts (a model mismatch, motors near
    saturation) count as much as one long run; a single good sample does not clear them."""

    def __init__(self, cfg: SafetyConfig):
        self.cfg = cfg
        self._samples: deque[tuple[float, float]] = deque()  # (t_s, seconds of outlier it closes)
        self._bad_s = 0.0
        self._last: tuple[float, bool] | None = None  # (t_s, outlier) of the previous sample

    @property
    def outlier_fraction(self) -> float:
        """Fraction of the last window with NIS above the limit (0..1)."""
        return min(max(self._bad_s / self.cfg.outlier_window_s, 0.0), 1.0)  # running sums round off

    def update(self, t_s: float, healthy: bool, nis: float) -> bool:
        """True while the estimator is to be distrusted: unhealthy now, or outliers over too much of the window."""
        outlier = not math.isfinite(nis) or nis > self.cfg.max_nis
        last = self._last
        if last is not None and t_s > last[0]:
            # the interval since the previous sample counts as outlier if either end was one
            bad = (t_s - last[0]) if (outlier or last[1]) else 0.0
            self._samples.append((t_s, bad))
            self._bad_s += bad
        self._last = (t_s, outlier)
        start = t_s - self.cfg.outlier_window_s
        while self._samples and self._samples[0][0] <= start:
            self._bad_s -= self._samples.popleft()[1]
        if not healthy or not math.isfinite(nis):
            return True
        return self._bad_s >= self.cfg.outlier_fraction * self.cfg.outlier_window_s - 1e-12


class RunawayGuard:
    """Stops an interaction that the force estimate alone would let run away: a reference held
    against the geofence for more than `runaway_wall_s`, a reference still moving while the
    innovations say the model is off (`runaway_outlier_fraction` of the watch window), or an
    interaction longer than `max_interaction_s`. None of these reads f̂, so a biased estimate
    (a wrong thrust curve, saturated motors) cannot keep it going. Also keeps the geofence
    episodes, so the operator is told once per episode, not once per tick."""

    def __init__(self, cfg: SafetyConfig):
        self.cfg = cfg
        self._wall_since: float | None = None
        self._off_wall_since: float | None = None
        self._interaction_since: float | None = None
        self.wall_episode = False  # the reference touched the fence and has not left it for WALL_EPISODE_GAP_S

    def touched_wall(self, t_s: float, touched: bool) -> bool:
        """Feed whether the reference is at the fence; True when a new episode starts (say it once)."""
        if touched:
            self._off_wall_since = None
            if self._wall_since is None:
                self._wall_since = t_s
            new = not self.wall_episode
            self.wall_episode = True
            return new
        self._wall_since = None
        if self.wall_episode:
            if self._off_wall_since is None:
                self._off_wall_since = t_s
            elif t_s - self._off_wall_since >= WALL_EPISODE_GAP_S:
                self.wall_episode = False
        return False

    def check(self, t_s: float, interacting: bool, ref_speed_m_s: float, outlier_fraction: float) -> str | None:
        """The reason to stop the interaction now, or None."""
        if not interacting:
            self._interaction_since = None
            return None
        if self._interaction_since is None:
            self._interaction_since = t_s
        cfg = self.cfg
        if self._wall_since is not None and t_s - self._wall_since >= cfg.runaway_wall_s:
            return f"reference against the geofence for {t_s - self._wall_since:.1f} s"
        if outlier_fraction >= cfg.runaway_outlier_fraction and ref_speed_m_s > MOVING_M_S:
            return (f"reference moving at {ref_speed_m_s:.2f} m/s while {100 * outlier_fraction:.0f} % of the "
                    f"last {cfg.outlier_window_s:g} s of poses disagree with the model")
        if t_s - self._interaction_since >= cfg.max_interaction_s:
            return f"interaction for {t_s - self._interaction_since:.0f} s without a pause"
        return None
