"""Asyncio wiring: mocap adapter → ControlLoop.step → vehicle link, plus the flight sequence.

Every mocap frame drives one tick as soon as it arrives; a watchdog timer, re-armed by every tick,
ticks at the controller rate when frames stop, so the setpoint stream PX4 needs for OFFBOARD never
pauses (a timer rather than a polling task: with a fleet, N tasks waking at 100 Hz would cost more
than the ticks they guard). Everything the faces
(daemon, TUI) show comes from `Runtime.snapshot()`.
"""

from __future__ import annotations

import asyncio
import gc
import math
import time
from typing import Callable

import numpy as np

from groundstation.config import Config
from groundstation.flightlog import FlightLog
from groundstation.identification import vehicle_params
from groundstation.link.base import VehicleLink
from groundstation.loop import ControlLoop
from groundstation.mocap.base import MocapAdapter
from groundstation.replay.inputlog import InputLogWriter
from groundstation.replay.recorder import RecordingLoop
from groundstation.types import Mode

STREAM_BEFORE_OFFBOARD_S = 1.2  # PX4 wants > 2 Hz for 1 s before it accepts OFFBOARD
MAV_CMD_SET_MESSAGE_INTERVAL, MAV_RESULT_ACCEPTED = 511, 0
TRIMMED_STREAMS = ((30, "ATTITUDE"), (31, "ATTITUDE_QUATERNION"), (32, "LOCAL_POSITION_NED"))  # MAVLink ids
HIGHRES_IMU_ID = 105
# without accelerometer fusion HIGHRES_IMU only goes to the log too: trimmed with the others (PX4's
# onboard link streams it at 50 Hz, over half of all a vehicle sends, each frame ~60 µs to decode)
TRIMMED_UNFUSED = ((HIGHRES_IMU_ID, "HIGHRES_IMU"),)
# with the poses on the vehicle link too (`--mocap vehicle`), the IMU is asked for no faster than this: with
# it at 200 Hz beside them the pose stream had 0.3 s gaps, a mocap loss (PX4 SIH once, sim_bridge once under
# load, the day the rate went to 200); not seen at 100 Hz
SHARED_LINK_IMU_HZ = 100.0


class FlightError(RuntimeError):
    """The flight sequence could not go on (no OFFBOARD, arming refused, ...)."""


class LatencyWindow:
    """Tick latencies (mocap datagram received → setpoint sent, s) since the last `take()`."""

    def __init__(self, capacity: int = 4096):
        self._values = np.empty(capacity)
        self._n = 0

    def add(self, latency_s: float) -> None:
        if self._n < len(self._values):
            self._values[self._n] = latency_s
            self._n += 1

    def take(self) -> dict:
        """{"n", "p50_ms", "p99_ms", "max_ms"} of the window, which then starts again."""
        values, self._n = self._values[:self._n], 0
        if not len(values):
            return {"n": 0, "p50_ms": None, "p99_ms": None, "max_ms": None}
        p50, p99 = np.percentile(values, (50, 99)) * 1e3
        return {"n": int(len(values)), "p50_ms": round(float(p50), 3), "p99_ms": round(float(p99), 3),
                "max_ms": round(float(values.max()) * 1e3, 3)}


class Runtime:
    def __init__(self, cfg: Config, link: VehicleLink, mocap: MocapAdapter,
                 log: FlightLog | None = None, on_event: Callable[[float, str], None] | None = None):
        self.cfg = cfg
        self.link = link
        self.mocap = mocap
        if hasattr(mocap, "bind_link"):
            mocap.bind_link(link)  # a pose source that reads the vehicle's own telemetry (--mocap vehicle)
        # with a flight log, every input of the loop goes to STEM.inputs too (groundstation replay)
        self.inputs = InputLogWriter(log.inputs_path) if log is not None else None
        self.loop = RecordingLoop(cfg, self.inputs) if self.inputs is not None else ControlLoop(cfg)
        self.log = log
        self.on_event = on_event
        self._tasks: list[asyncio.Task] = []
        self._watchdog: asyncio.TimerHandle | None = None
        self._guarding = False  # from the end of start() to close(): the watchdog keeps the stream up
        self._watchdog_period_s = 1.0 / cfg.controller.rate_hz
        self._first_pose = asyncio.Event()
        self._landed = asyncio.Event()
        self._asked_px4_land = False
        self._disarm_task: asyncio.Task | None = None
        self._was_flying = False
        self._streaming_since_s: float | None = None  # the first setpoint sent to the connected vehicle
        self.ticks = 0
        self.latency = LatencyWindow()
        self._forward_odometry = cfg.link.forward_odometry and getattr(mocap, "forwards_as_vision", True)
        self.vehicle_params: dict[str, float | None] = {}
        self._restore_params: dict[str, float] = {}  # what this flight changed on the vehicle

    # ---- lifecycle --------------------------------------------------------------------------
    async def start(self) -> None:
        await self.mocap.start()
        self._tasks.append(asyncio.create_task(self._pose_task()))
        await self.link.connect()
        self._event(f"vehicle sysid {self.cfg.vehicle.sysid} connected, mode {self.link.status.flight_mode}")
        await self._adopt_vehicle_params()
        if self.cfg.link.telemetry_hz > 0 and not hasattr(self.mocap, "bind_link"):
            self._spawn(self._trim_telemetry(self.cfg.link.telemetry_hz,
                                             TRIMMED_STREAMS + (() if self.cfg.estimator.imu_fusion else TRIMMED_UNFUSED)))
        if self.cfg.estimator.imu_fusion:
            self._spawn(self._stream_imu(self._imu_rate_hz()))
        # what exists by now (modules, config, tables) lives as long as the process: out of the
        # collector's generations, so an occasional full collection in the middle of a tick costs
        # microseconds instead of ~20 ms (measured with the daemon's imports), and gen-1 ones ~0.5 ms less
        gc.freeze()
        self._guarding = True
        self._arm_watchdog(1.5 * self._watchdog_period_s)

    async def _adopt_vehicle_params(self) -> None:
        """What the vehicle tells, logged and used (vehicle_params.adoption: a .tlog replay adopts the same)."""
        params = await vehicle_params.read(self.link)
        self.vehicle_params = params
        self._event(vehicle_params.summary(params))
        now = time.monotonic()
        calls, lines = vehicle_params.adoption(params, self.cfg)
        for method, args in calls:
            getattr(self.loop, method)(now, *args)
            if method == "set_hover_thrust":
                self.link.status.hover_thrust_param = args[0]
        for line in lines:
            self._event(line)
        if self.cfg.yaw.admittance and (params["MC_YAWRATE_I"] or 0.0) > 0.0:
            await self._free_yaw(params["MC_YAWRATE_I"])

    async def _free_yaw(self, integral_gain: float) -> None:
        """Yaw admittance on a vehicle whose yaw-rate loop integrates: a steady twist would be taken up by
        that integrator and fade from the estimate (and push back when let go). Its I gain is set to 0
        for the flight, and restored at the end."""
        if await self.link.set_param("MC_YAWRATE_I", 0.0):
            self._restore_params["MC_YAWRATE_I"] = integral_gain
            self._event(f"yaw admittance: MC_YAWRATE_I {integral_gain:g} -> 0 for the flight (a twist must show in "
                        "the yaw rate, not be taken up by the vehicle's integrator); restored at the end")
        else:
            self._event("yaw admittance: MC_YAWRATE_I could not be set to 0: a steady twist will fade as the vehicle's "
                        "yaw integrator takes it up")

    async def close(self) -> None:
        self._guarding = False
        if self._watchdog is not None:
            self._watchdog.cancel()
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        for name, value in self._restore_params.items():
            ok = self.link.status.connected and await self.link.set_param(name, value)
            self._event(f"{name} restored to {value:g}" if ok else f"{name} NOT restored to {value:g}: set it by hand")
        self._drain_events()
        self.mocap.close()
        self.link.close()
        if self.inputs is not None:
            self.inputs.close()
        if self.log is not None:
            self.log.close()

    # ---- flight sequence --------------------------------------------------------------------
    async def wait_for_pose(self, timeout_s: float = 5.0) -> None:
        try:
            await asyncio.wait_for(self._first_pose.wait(), timeout_s)
        except asyncio.TimeoutError:
            raise FlightError(f"no mocap pose for body {self.cfg.mocap.body_name!r} within {timeout_s:.0f} s") from None

    async def takeoff(self) -> None:
        """Stream setpoints, switch to OFFBOARD, arm, then shape the reference upwards.
        (Offboard first, then arm: this order also works on a PX4 without GPS.)"""
        await self.wait_for_pose()
        # the stream runs from the first pose on (the ticks): by now, after the connect and the
        # parameter reads, it has usually run long enough already
        deadline = time.monotonic() + STREAM_BEFORE_OFFBOARD_S + self.cfg.mission.offboard_timeout_s
        while self._streaming_since_s is None or time.monotonic() < self._streaming_since_s + STREAM_BEFORE_OFFBOARD_S:
            if time.monotonic() > deadline:
                raise FlightError("no setpoint stream reached the vehicle")
            await asyncio.sleep(0.05)
        deadline = time.monotonic() + self.cfg.mission.offboard_timeout_s
        while not await self.link.set_offboard():
            if time.monotonic() > deadline:
                raise FlightError("the vehicle refused OFFBOARD")
            await asyncio.sleep(0.5)
        self._event("OFFBOARD accepted")
        while not await self.link.arm():
            if time.monotonic() > deadline:
                raise FlightError("the vehicle refused to arm")
            await asyncio.sleep(0.5)
        self._event("armed")
        self._landed.clear()
        self._was_flying = True
        if not self.loop.takeoff(time.monotonic()):
            raise FlightError(f"cannot take off in mode {self.loop.mode.value}")

    async def land(self, timeout_s: float = 30.0) -> bool:
        """Land (if flying) and wait until touchdown and disarm; True when it ended on the ground."""
        if self.loop.land(time.monotonic()):
            self._drain_events()
        if not self._was_flying:
            return True
        try:
            await asyncio.wait_for(self._landed.wait(), timeout_s)
        except asyncio.TimeoutError:
            self._event(f"landing not finished after {timeout_s:.0f} s")
            return False
        return True

    async def resume(self) -> bool:
        """The operator's go-ahead after a link loss: hold where the vehicle is and take OFFBOARD
        back (the setpoint stream restarts first, as PX4 requires)."""
        if not self.loop.resume(time.monotonic(), self.link.status):
            return False
        if self.loop.mode == Mode.LANDED:
            self._was_flying = False
            self._landed.set()
            return True
        await asyncio.sleep(STREAM_BEFORE_OFFBOARD_S)
        ok = await self.link.set_offboard()
        self._event("OFFBOARD taken back" if ok else "OFFBOARD refused after resume: landing")
        if not ok:
            self.loop.enter_failsafe(time.monotonic(), "OFFBOARD refused after resume")
        self._asked_px4_land = False
        return ok

    async def kill(self) -> None:
        """Forced disarm: the motors stop wherever the vehicle is."""
        self._event("KILL: forced disarm")
        ok = await self.link.disarm(force=True)
        self._event("kill acknowledged" if ok else "kill NOT acknowledged")
        self.loop.landed_by_vehicle(time.monotonic())

    # ---- the tick ---------------------------------------------------------------------------
    async def _pose_task(self) -> None:
        set_consumer = getattr(self.mocap, "set_consumer", None)
        if set_consumer is None:
            async for pose in self.mocap:
                self._on_pose(pose)
            return
        # the adapter calls us from its socket callback (no queue hop, no task switch per pose); this
        # task only waits, and ends with a tick's exception as the loop above would
        failed = asyncio.get_running_loop().create_future()

        def consume(pose) -> None:
            try:
                self._on_pose(pose)
            except Exception as exc:
                set_consumer(None)
                if not failed.done():
                    failed.set_exception(exc)

        set_consumer(consume)
        try:
            await failed
        finally:
            set_consumer(None)

    def _on_pose(self, pose) -> None:
        self._tick(pose)
        self._first_pose.set()

    def _arm_watchdog(self, delay_s: float) -> None:
        if self._watchdog is not None:
            self._watchdog.cancel()
        self._watchdog = asyncio.get_running_loop().call_later(delay_s, self._on_watchdog)

    def _on_watchdog(self) -> None:
        self._watchdog = None
        self._tick(None)

    def _tick(self, pose) -> None:
        now = time.monotonic()
        cmd = self.loop.step(pose, now, self.link.status)
        # the pose goes on to the vehicle as external vision, with the setpoint where the link can
        # (never the vehicle's own estimate back to it: _forward_odometry)
        forward = pose if pose is not None and self._forward_odometry else None
        if cmd is not None:
            if self.link.send(cmd, forward) and self._streaming_since_s is None and self.link.status.connected:
                self._streaming_since_s = now
        elif forward is not None:
            self.link.send_pose(forward)
        latency_s = math.nan
        if pose is not None:
            latency_s = time.monotonic() - pose.received_s
            self.latency.add(latency_s)
        if self._guarding:
            self._arm_watchdog(self._watchdog_period_s if pose is None else 1.5 * self._watchdog_period_s)
        self.ticks += 1
        if self.log is not None:
            self.log.record_values(self.loop.log_values(now), self.link.status, latency_s)
        self._supervise(now)
        self._drain_events()

    def _supervise(self, now: float) -> None:
        """React to what the loop and the vehicle report: land requests, touchdown, disarm."""
        loop, vehicle = self.loop, self.link.status
        flying = loop.mode not in (Mode.IDLE, Mode.LANDED)
        silence = now - vehicle.last_rx_t_s
        if flying and vehicle.connected and silence > self.cfg.safety.link_lost_s:
            loop.link_lost(now, f"nothing heard from the vehicle for {silence:.1f} s")
        if loop.mode == Mode.FAILSAFE and loop.failsafe_action == "px4_land" and not self._asked_px4_land:
            self._asked_px4_land = True
            self._spawn(self._ask_px4_land())
        if flying and self._was_flying and vehicle.connected and not vehicle.armed \
                and loop.mode not in (Mode.TAKEOFF, Mode.LINK_LOST):
            loop.landed_by_vehicle(now)
        if loop.mode == Mode.LANDED and self._was_flying:
            if vehicle.armed and self._disarm_task is None:
                self._disarm_task = self._spawn(self._disarm())
            elif not vehicle.armed:
                self._was_flying = False
                self._disarm_task = None
                self._landed.set()

    async def _trim_telemetry(self, rate_hz: float, streams) -> None:
        """The vehicle's attitude and position streams at `rate_hz`: an external mocap flies the
        vehicle, these only go to the log (`[link] telemetry_hz`)."""
        names = []
        for msg_id, name in streams:
            if await self.link.command(MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate_hz) == MAV_RESULT_ACCEPTED:
                names.append(name)
        refused = [name for _, name in streams if name not in names]
        self._event(f"telemetry {', '.join(names) or 'none'} at {rate_hz:g} Hz"
                    + (f" ({', '.join(refused)} refused by the vehicle)" if refused else ""))

    def _imu_rate_hz(self) -> float:
        """`[link] imu_hz`, but at most SHARED_LINK_IMU_HZ when the poses are the vehicle's own telemetry
        on the same link (`--mocap vehicle`): there a pose stream with gaps is a mocap loss."""
        rate = self.cfg.link.imu_hz
        if hasattr(self.mocap, "bind_link") and rate > SHARED_LINK_IMU_HZ:
            self._event(f"HIGHRES_IMU asked for at {SHARED_LINK_IMU_HZ:g} Hz, not {rate:g}: the poses share the vehicle link")
            return SHARED_LINK_IMU_HZ
        return rate

    async def _stream_imu(self, rate_hz: float) -> None:
        """The vehicle's accelerometer into the estimator ([estimator] imu_fusion): HIGHRES_IMU asked
        for at `rate_hz`, each sample handed to the loop on our clock."""
        if not hasattr(self.link, "on_imu"):
            self._event("imu_fusion: this link kind does not stream HIGHRES_IMU; poses only")
            return
        self.link.on_imu = self.loop.on_imu
        result = await self.link.command(MAV_CMD_SET_MESSAGE_INTERVAL, HIGHRES_IMU_ID, 1e6 / rate_hz)
        self._event(f"accelerometer fusion: HIGHRES_IMU at {rate_hz:g} Hz"
                    + ("" if result == MAV_RESULT_ACCEPTED else " (rate refused by the vehicle: at its own rate)"))

    async def _ask_px4_land(self) -> None:
        ok = await self.link.land()
        self._event("AUTO.LAND accepted by the vehicle" if ok else "AUTO.LAND refused by the vehicle")

    async def _disarm(self) -> None:
        for _ in range(10):
            if await self.link.disarm():
                self._event("disarmed")
                return
            await asyncio.sleep(0.3)
        self._event("disarm refused")

    def _spawn(self, coro) -> asyncio.Task:
        task = asyncio.create_task(coro)
        self._tasks.append(task)
        return task

    def _event(self, text: str) -> None:
        self.loop.events.append((time.monotonic(), text))
        self._drain_events()

    def _drain_events(self) -> None:
        events, self.loop.events = self.loop.events, []
        for t, text in events:
            if self.log is not None:
                self.log.event(t, text)
            if self.on_event is not None:
                self.on_event(t, text)

    # ---- what the faces show ----------------------------------------------------------------
    def snapshot(self) -> dict:
        now = time.monotonic()
        s = self.loop.status(now)
        v = self.link.status

        def vec(a: np.ndarray) -> list[float]:
            return [round(float(x), 4) for x in a]

        return {
            "sysid": self.cfg.vehicle.sysid, "body": self.cfg.mocap.body_name,
            "t": round(now, 3), "mode": s.mode.value, "armed": v.armed, "flight_mode": v.flight_mode,
            "landed_state": v.landed_state.name.lower(), "position": vec(s.position_ned_m),
            "velocity": vec(s.velocity_ned_m_s), "reference": vec(s.reference_ned_m),
            "f_hat_n": vec(s.force_ned_n), "f_hat_norm_n": round(s.force_norm_n, 4),
            "threshold_n": s.threshold_n, "dwell_elapsed_s": round(s.dwell_elapsed_s, 3),
            "hover_thrust": round(s.hover_thrust, 4), "thrust": round(s.thrust_norm, 4),
            "mocap_rate_hz": round(self.mocap.stats.rate_hz, 1), "pose_age_s": round(s.pose_age_s, 4),
            "heartbeat_age_s": round(now - v.heartbeat_t_s, 3) if v.connected else None,
            "estimator_healthy": s.estimator_healthy, "nis": round(s.nis, 3),
            "failsafe_reason": s.failsafe_reason, "poses_rejected": dict(self.loop.gate.rejected),
            "admittance_enabled": s.admittance_enabled, "admittance_note": s.admittance_note,
            "noise_floor_n": None if s.noise_floor_n is None else round(s.noise_floor_n, 4),
            "safe_threshold_n": None if s.safe_threshold_n is None else round(s.safe_threshold_n, 4),
            "link": dict(v.counters), "mocap": self.mocap.stats.as_dict(), "ticks": self.ticks,
        }
