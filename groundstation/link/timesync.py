"""The vehicle's boot clock against ours, from MAVLink TIMESYNC round trips.

A TIMESYNC with tc1 = 0 is a request: the receiver answers with tc1 = its own clock (ns) and ts1
echoed. PX4 answers ours (tc1 = its hrt boot clock, the clock of every time_boot_ms / time_usec it
sends) and sends its own requests at 10 Hz, which we answer on time.monotonic_ns()'s clock — the
clock our ODOMETRY time_usec is on, so PX4's own timesync can place our poses at their capture time.
The answer's tc1 is the middle of the request's stay here (the kernel's receive time to our answer):
PX4 takes tc1 as the middle of its round trip, so a request that waited for a busy loop costs PX4's
estimate nothing but a longer round trip (link/mavlink.py: the link's receive times are the kernel's).

From our requests: offset = tc1 − (ts1 + now)/2 (vehicle − host) with a round trip of now − ts1, now
being when the kernel received the reply, however late the loop read it.
The vehicle's clock drifts against ours (PX4 SITL in lockstep: ~0.2 %), so the offset is a line
in host time fitted to the recent low-round-trip samples, not a constant: a pose stamped on the
vehicle's clock keeps the right age for as long as it flies.
"""

from __future__ import annotations

from collections import deque

import numpy as np

WINDOW_S = 60.0  # the line is fitted to the samples of this last stretch of host time
MIN_SPAN_S = 2.0  # below this span the drift is not measurable yet: the median offset is used
RTT_SLACK_S = 0.0005  # a sample whose round trip exceeds the fastest recent one by more is skewed by queueing
MAX_SAMPLES = 600


class VehicleClock:
    def __init__(self):
        self._samples: deque[tuple[float, float, float]] = deque(maxlen=MAX_SAMPLES)  # (host mid s, offset s, rtt s)
        self._fit: tuple[float, float, float] | None = None  # (t_ref host s, offset at t_ref, skew s/s)
        self.replies = 0
        self.min_rtt_s: float | None = None

    @property
    def synced(self) -> bool:
        return self._fit is not None

    @property
    def skew_ppm(self) -> float | None:
        """How much faster the vehicle's clock runs than ours, parts per million."""
        return None if self._fit is None else self._fit[2] * 1e6

    def on_reply(self, tc1_ns: int, ts1_ns: int, now_ns: int) -> bool:
        """A reply to one of our requests (ts1 = when we sent it, our ns); False if it is not one."""
        rtt_s = (now_ns - ts1_ns) * 1e-9
        if tc1_ns <= 0 or not 0.0 <= rtt_s < 1.0:
            return False
        host_mid_s = (ts1_ns + now_ns) * 0.5e-9
        self._samples.append((host_mid_s, tc1_ns * 1e-9 - host_mid_s, rtt_s))
        self.replies += 1
        self._refit(now_ns * 1e-9)
        return True

    def to_local_s(self, vehicle_s: float) -> float | None:
        """A time on the vehicle's boot clock as time.monotonic(); None until synchronised."""
        if self._fit is None:
            return None
        t_ref, offset, skew = self._fit
        # vehicle = host + offset + skew (host − t_ref)  ⇒  host = (vehicle − offset + skew t_ref)/(1 + skew)
        return (vehicle_s - offset + skew * t_ref) / (1.0 + skew)

    def _refit(self, now_s: float) -> None:
        while self._samples and self._samples[0][0] < now_s - WINDOW_S:
            self._samples.popleft()
        rtts = [s[2] for s in self._samples]
        self.min_rtt_s = min(rtts)
        good = np.array([s for s in self._samples if s[2] <= self.min_rtt_s + RTT_SLACK_S])
        t, offset = good[:, 0], good[:, 1]
        t_ref = float(t[-1])
        if t[-1] - t[0] < MIN_SPAN_S:
            self._fit = (t_ref, float(np.median(offset)), 0.0)
            return
        skew, at_ref = np.polyfit(t - t_ref, offset, 1)
        self._fit = (t_ref, float(at_ref), float(skew))
