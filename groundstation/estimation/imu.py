"""Accelerometer samples for the estimator, and the queue that hands them over in time order.

Poses and IMU samples reach the ground station out of order by a few milliseconds (the mocap's
latency differs from the radio's), and the filter only moves forward in time. So the loop holds IMU
samples back until a pose newer than them has arrived, and then fuses them first, oldest first:

    on each HIGHRES_IMU:  queue.push(ImuSample(t_s, (xacc, yacc, zacc)))   # t_s on our clock
    before a pose at t (dead-reckoning to now = t: the same without the pose's own steps):
        samples = merged(queue.due(t, estimator.t_s), loop.IMU_MERGE_S)   # back-to-back pairs as one
        for sample in those before t − ε:
            estimator.predict(sample.t_s, *commands averaged over [estimator.t_s, sample.t_s])
            estimator.update_imu(sample)
        estimator.predict(t, …)
        for sample in the rest: estimator.update_imu(the sample, taken as at t)
        estimator.update(pose)

(ε = loop.IMU_AT_POSE_S: a sample that close before the pose costs no predict of its own.)

A sample older than the filter's time (a pose newer than it was fused already, or the filter dead-
reckoned past it) can no longer be fused: due() drops it and counts it in `late`.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

from groundstation.config import EstimatorConfig
from groundstation.estimation.base import TIME_TOLERANCE_S


@dataclass(frozen=True)
class ImuSample:
    """One accelerometer sample: PX4's HIGHRES_IMU xacc, yacc, zacc.

    `t_s` is its time on the ground station's monotonic clock (HIGHRES_IMU's time_usec is on the
    vehicle's boot clock; the link maps it). The specific force (acceleration minus gravity) is in
    body FRD, m/s²: about (0, 0, −9.81) in hover. PX4 sends it with EKF2's bias estimate removed."""

    t_s: float
    specific_force_frd_m_s2: np.ndarray  # (3,)


class ImuQueue:
    """IMU samples waiting for the poses around them (see the module docstring for the loop's side).

    With [estimator] imu_fusion off, push() keeps nothing, so the loop's code is the same either
    way. At most `capacity` samples wait (a few pose periods' worth is all that is ever needed);
    beyond that the oldest is dropped and counted in `overflow`."""

    def __init__(self, estimator_cfg: EstimatorConfig, capacity: int = 256):
        self.enabled = estimator_cfg.imu_fusion
        self.capacity = capacity
        self.late = 0  # older than the filter's time when due: never fused
        self.overflow = 0  # pushed out by newer samples before any pose came
        self._items: list[tuple[float, int, ImuSample]] = []  # sorted by time; the counter breaks ties
        self._count = 0

    def __len__(self) -> int:
        return len(self._items)

    def push(self, sample: ImuSample) -> None:
        if not self.enabled:
            return
        self._count += 1
        bisect.insort(self._items, (float(sample.t_s), self._count, sample))
        if len(self._items) > self.capacity:
            del self._items[0]
            self.overflow += 1

    def due(self, t_s: float, filter_t_s: float | None) -> list[ImuSample]:
        """The samples taken at or before t_s, oldest first, removed from the queue; those older
        than the filter time `filter_t_s` (None: not initialized, nothing is fusable yet) are
        dropped and counted in `late`."""
        end = bisect.bisect_right(self._items, (float(t_s), float("inf")))
        taken, self._items[:end] = self._items[:end], []
        if filter_t_s is None:
            self.late += len(taken)
            return []
        fresh = [sample for t, _, sample in taken if t >= filter_t_s - TIME_TOLERANCE_S]
        self.late += len(taken) - len(fresh)
        return fresh


def merged(samples: list[ImuSample], span_s: float) -> list[ImuSample]:
    """Consecutive samples (oldest first) within `span_s` of the first of their group, each group
    as one: its mean, at its mean time. HIGHRES_IMU is already a mean over PX4's integration
    interval, so the mean of back-to-back samples is the mean over their joint interval, centred
    where the times' mean says; one UKF update of it costs half of two, and its noise (measured so
    by the hover calibration) carries what both did. Averaging also cuts the rotors' tone further."""
    out: list[ImuSample] = []
    group: list[ImuSample] = []
    for sample in samples:
        if group and sample.t_s - group[0].t_s > span_s:
            out.append(_mean(group))
            group = []
        group.append(sample)
    if group:
        out.append(_mean(group))
    return out


def _mean(group: list[ImuSample]) -> ImuSample:
    if len(group) == 1:
        return group[0]
    forces = [s.specific_force_frd_m_s2 for s in group]
    # sum() of the few 3-vectors: a fifth of np.mean's cost, once a tick
    return ImuSample(sum(s.t_s for s in group) / len(group), sum(forces[1:], forces[0]) / len(group))
