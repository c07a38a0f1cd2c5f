"""Helpers the real-system adapters share: a remote capture clock mapped onto ours, frame gaps and
tracking-lost events. No frame maths here (that is `groundstation/frames.py`).
"""

from __future__ import annotations

from collections import deque

from groundstation.mocap.base import MocapStats

CLOCK_WINDOW_S = 10.0  # the offset is the smallest delay seen over this long (tolerates clock drift)
CLOCK_RESET_S = 1.0  # an offset jump larger than this means the remote clock restarted
REORDER_FRAMES = 100  # a frame number this far behind the last is late; further back is a restart


class RemoteClock:
    """Maps capture timestamps on a remote clock (a QTM measurement's µs, a vehicle's time_boot_ms)
    onto `time.monotonic()`.

    `arrival − remote` is the clock offset plus this frame's delay; its minimum over the last
    `CLOCK_WINDOW_S` is the offset plus the delay of the fastest frame, which no timestamp can show:
    `min_latency_s` supplies it (0 when the sender stamps the moment it sends, as a vehicle does).
    The latency this gives is therefore `min_latency_s` plus the delay beyond the fastest frame.
    """

    def __init__(self, min_latency_s: float = 0.0, window_s: float = CLOCK_WINDOW_S):
        self.min_latency_s = min_latency_s
        self.window_s = window_s
        self.resets = 0
        self._window: deque[tuple[float, float]] = deque()  # (arrival, offset), offsets increasing

    def to_local(self, remote_s: float, arrival_s: float) -> float:
        """The capture time of a frame stamped `remote_s` that arrived at `arrival_s` (monotonic)."""
        offset = arrival_s - remote_s
        w = self._window
        if w and abs(offset - w[0][1]) > CLOCK_RESET_S:
            w.clear()
            self.resets += 1
        while w and w[-1][1] >= offset:
            w.pop()
        w.append((arrival_s, offset))
        while w[0][0] < arrival_s - self.window_s:
            w.popleft()
        return remote_s + w[0][1] - self.min_latency_s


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
