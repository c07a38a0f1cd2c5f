"""Helpers the real-system adapters share: a remote capture clock mapped onto ours, frame gaps and
tracking-lost events. No frame maths here (that is `groundstation/frames.py`).
"""

from __future__ import annotations

import math
from collections import deque

from groundstation.mocap.base import MocapStats

CLOCK_WINDOW_S = 20.0  # the offset is the lower envelope of the delays seen over this long ...
CLOCK_BUCKET_S = 1.0  # ... kept as one fastest frame per bucket, through which the drift is fitted
CLOCK_RESET_S = 1.0  # an offset jump larger than this means the remote clock restarted
REORDER_FRAMES = 100  # a frame number this far behind the last is late; further back is a restart


class RemoteClock:
    """Maps capture timestamps on a remote clock (a QTM measurement's µs, a vehicle's time_boot_ms)
    onto `time.monotonic()`, following a remote clock that drifts against ours.

    `arrival − remote` is the clock offset plus this frame's delay. The fastest frame of each
    CLOCK_BUCKET_S is kept over CLOCK_WINDOW_S; a line fitted through them gives the drift, and the
    lowest of them carried to now along that line is the offset plus the delay of the fastest frame,
    which no timestamp can show: `min_latency_s` supplies it (0 when the sender stamps the moment
    it sends, as a vehicle does). Without the drift a clock running 0.2 % slow (PX4 SITL in
    lockstep) would make every pose look up to window × drift older than it is.
    """

    def __init__(self, min_latency_s: float = 0.0, window_s: float = CLOCK_WINDOW_S):
        self.min_latency_s = min_latency_s
        self.window_s = window_s
        self.resets = 0
        self.skew = 0.0  # d(offset)/d(arrival): how much slower the remote clock runs, s/s
        self._buckets: deque[tuple[float, float]] = deque()  # (arrival, offset) of each bucket's fastest frame
        self._bucket_start = -math.inf

    def to_local(self, remote_s: float, arrival_s: float) -> float:
        """The capture time of a frame stamped `remote_s` that arrived at `arrival_s` (monotonic)."""
        offset = arrival_s - remote_s
        b = self._buckets
        if b and abs(offset - self._envelope(arrival_s)) > CLOCK_RESET_S:
            b.clear()
            self.skew = 0.0
            self.resets += 1
        if not b or arrival_s - self._bucket_start >= CLOCK_BUCKET_S:
            self._bucket_start = arrival_s
            b.append((arrival_s, offset))
            while b[0][0] < arrival_s - self.window_s:
                b.popleft()
            self._fit()
        elif offset - self.skew * (arrival_s - b[-1][0]) < b[-1][1]:
            b[-1] = (arrival_s, offset)  # the fastest frame of this bucket so far
        return remote_s + min(self._envelope(arrival_s), offset) - self.min_latency_s

    def _envelope(self, arrival_s: float) -> float:
        """The fastest frames' offset carried to `arrival_s` along the fitted drift."""
        skew = self.skew
        return min(o + skew * (arrival_s - a) for a, o in self._buckets)

    def _fit(self) -> None:
        if len(self._buckets) < 3:
            return
        a = [x for x, _ in self._buckets]
        o = [y for _, y in self._buckets]
        am, om = sum(a) / len(a), sum(o) / len(o)
        den = sum((x - am) ** 2 for x in a)
        self.skew = sum((x - am) * (y - om) for x, y in zip(a, o)) / den if den > 0 else 0.0


class FrameTracker:
    """Counts frames lost in transport (gaps in the system's frame numbers) and tracking-lost
    events (the body going from tracked to not tracked) into a `MocapStats`."""

    def __init__(self, stats: MocapStats, modulo: int = 2**32):
        self.stats = stats
        self.modulo = modulo
        self._last: int | None = None
        self._tracked: dict[str, bool] = {}

    def frame(self, number: int) -> bool:
        """Account for frame `number`; False if it is old or repeated (drop it)."""
        if self._last is not None:
            gap = (number - self._last) % self.modulo
            if gap == 0 or self.modulo - REORDER_FRAMES <= gap:
                return False  # a repeated or late (reordered) frame
            if gap <= self.modulo // 2:
                self.stats.dropped += gap - 1
            # else: the numbering went far back, the system restarted its count
        self._last = number
        return True

    def tracking(self, tracked: bool, body: str = "") -> None:
        """Whether `body` was tracked in this frame; its going from tracked to not is one event."""
        if self._tracked.get(body, True) and not tracked:
            self.stats.tracking_lost += 1
        self._tracked[body] = tracked
