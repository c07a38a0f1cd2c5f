"""The vehicle's own estimate as the pose source (`--mocap vehicle`): ATTITUDE_QUATERNION +
LOCAL_POSITION_NED over the vehicle link, their rates raised with MAV_CMD_SET_MESSAGE_INTERVAL.

For PX4 SITL and for flying without a motion-capture system. It is the lower-quality option: the
pose is PX4's EKF output (smoothed, with its own lag and its own errors, from GPS/baro/flow or SITL's
simulated sensors), at most at the rate the link and the EKF allow, and not independent of the
vehicle the force estimator is judging. It is never sent back to the vehicle as external vision
(`forwards_as_vision = False`): that would feed the EKF its own output.

Both messages are already NED / FRD (no frame conversion). A pose is made on each
LOCAL_POSITION_NED from the latest ATTITUDE_QUATERNION, its attitude carried to the position's
time_boot_ms with the body rates the same message reports. time_boot_ms is mapped onto our clock
by the link's TIMESYNC estimate of the vehicle's clock (drift included) once it has one, and until
then by `RemoteClock` (the fastest arrival, with no fixed latency: PX4 sends its estimate when it
is computed). A position that makes no pose is counted by its reason in `stats.skipped` (repeated
or late, no attitude within MAX_ATTITUDE_AGE_S, non-finite); nothing is counted as lost in transit
on a guess from the stream rate, since PX4 does not keep the rate it was asked for.

The adapter reads the link's messages through the link's `on_message` hook (both links have it),
chaining whatever observer was there before, and sends the interval requests with `link.command`.
"""

from __future__ import annotations

import asyncio
import time

import numpy as np

from groundstation import frames
from groundstation.mocap.base import MocapStats, PoseQueue
from groundstation.mocap.clock import FrameTracker, RemoteClock
from groundstation.types import Pose

MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_RESULT_ACCEPTED = 0
ATTITUDE_QUATERNION, LOCAL_POSITION_NED = 31, 32
MAX_ATTITUDE_AGE_S = 0.05  # an attitude older than this (vs. the position) does not make a pose
RATE_REQUEST_TRIES = 5


class VehicleTelemetryMocap:
    forwards_as_vision = False  # the vehicle's own estimate: never echoed back as ODOMETRY

    def __init__(self, body_name: str, rate_hz: float):
        self.body_name = body_name
        self.rate_hz = rate_hz
        self.stats = MocapStats()
        self.clock = RemoteClock(min_latency_s=0.0)
        self._frames = FrameTracker(self.stats)
        self._queue = PoseQueue()
        self._link = None
        self._attitude: tuple[float, np.ndarray, np.ndarray] | None = None  # (t_boot_s, q, rates)
        self._last_boot_s: float | None = None
        self._task: asyncio.Task | None = None
        self.rates_accepted: dict[int, bool] = {}

    def bind_link(self, link) -> None:
        """The runtime hands the adapter its vehicle link (before start)."""
        self._link = link

    async def start(self) -> None:
        if self._link is None:
            raise RuntimeError("--mocap vehicle needs the vehicle link (Runtime binds it)")
        previous = getattr(self._link, "on_message", None)

        def on_message(msg) -> None:
            self._on_message(msg)
            if previous is not None:
                previous(msg)

        self._link.on_message = on_message
        self._task = asyncio.create_task(self._request_rates())

    def close(self) -> None:
        if self._task is not None:
            self._task.cancel()

    async def _request_rates(self) -> None:
        """Once the vehicle is connected, ask for both messages at `rate_hz` (retrying a refusal)."""
        while not self._link.status.connected:
            await asyncio.sleep(0.05)
        interval_us = 1e6 / self.rate_hz
        for msg_id in (ATTITUDE_QUATERNION, LOCAL_POSITION_NED):
            for _ in range(RATE_REQUEST_TRIES):
                result = await self._link.command(MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)
                self.rates_accepted[msg_id] = result == MAV_RESULT_ACCEPTED
                if result == MAV_RESULT_ACCEPTED:
                    break
                await asyncio.sleep(0.5)

    def _on_message(self, msg) -> None:
        kind = msg.get_type()
        if kind == "ATTITUDE_QUATERNION":
            q = np.array([msg.q1, msg.q2, msg.q3, msg.q4], float)
            rates = np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed], float)
            if np.all(np.isfinite(q)) and np.linalg.norm(q) > 0.5:
                self._attitude = (msg.time_boot_ms * 1e-3, frames.quat_normalize(q),
                                  np.where(np.isfinite(rates), rates, 0.0))
        elif kind == "LOCAL_POSITION_NED":
            self._on_position(msg, time.monotonic())

    def _on_position(self, msg, arrival_s: float) -> None:
        t_boot = msg.time_boot_ms * 1e-3
        if self._last_boot_s is not None:
            if t_boot <= self._last_boot_s:
                self.stats.skip("repeated or late")
                return
        self._last_boot_s = t_boot
        p = np.array([msg.x, msg.y, msg.z], float)
        att = self._attitude
        finite = bool(np.all(np.isfinite(p)))
        fresh = att is not None and abs(t_boot - att[0]) <= MAX_ATTITUDE_AGE_S
        self._frames.tracking(finite and fresh)
        if not (finite and fresh):
            self.stats.skip("non-finite" if not finite else "no attitude within 50 ms")
            return
        t_att, q, rates = att
        q = frames.quat_normalize(frames.quat_mul(q, frames.quat_exp(rates * (t_boot - t_att))))
        t_capture = self.clock.to_local(t_boot, arrival_s)  # keeps its drift estimate current either way
        vehicle_clock = getattr(self._link, "clock", None)
        if vehicle_clock is not None and vehicle_clock.synced:
            t_capture = vehicle_clock.to_local_s(t_boot)
        self.stats.record(arrival_s, arrival_s - t_capture)
        self._queue.put(Pose(t_capture, p, q, self.body_name, arrival_s))

    def __aiter__(self):
        return self

    async def __anext__(self) -> Pose:
        return await self._queue.get()
