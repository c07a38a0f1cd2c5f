"""The vehicle link over MAVSDK 4.x (`mavsdk.asyncio`, the ctypes binding to the C++ core).

Connection, arming, kill, land, OFFBOARD start and the parameter read go through MAVSDK's asyncio
plugins (Action, Offboard, Param, Telemetry), which run MAVSDK's blocking calls in executor threads.
Two things use the synchronous plugin objects on the same system instead, both non-blocking calls of
a few µs, made on the event loop so their order is kept: the 100 Hz `set_attitude_rate` setpoint
(MAVSDK also repeats the last one at 20 Hz) and MavlinkDirect, which forwards the mocap pose as
ODOMETRY (MAVSDK's Mocap plugin stamps ODOMETRY `MAV_ESTIMATOR_TYPE_MOCAP`, which PX4's EKF2 does
not fuse; MavlinkDirect sends exactly the message the pymavlink link sends, estimator type VISION).

VehicleStatus is filled from MAVSDK telemetry (armed, landed state) and from the raw HEARTBEAT (PX4
custom mode, system status), all only from the configured vehicle sysid/compid. MavlinkDirect's
message tap also feeds `on_message` observers (the TUI, `--mocap vehicle`) with message objects that
read like pymavlink's: `get_type()`, `get_srcSystem()`, `get_srcComponent()` and the fields.
"""

from __future__ import annotations

import asyncio
import json
import math
import time

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkConnectionError
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.param import ParamAsync, ParamError
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkDirectError, MavlinkMessage
from mavsdk.plugins.offboard import AttitudeRate, Offboard, OffboardError

from groundstation.config import Config, ConfigError
from groundstation.link import px4
from groundstation.link.base import odometry_pose_covariance
from groundstation.types import Command, LandedState, Pose, VehicleStatus

MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD, MAV_ESTIMATOR_TYPE_VISION = 1, 12, 2
MAV_MODE_FLAG_SAFETY_ARMED = 128
SYSTEM_POLL_S = 0.05


def mavsdk_url(url: str) -> str:
    """A pymavlink-style URL (udpin:HOST:PORT, udpout:, tcp:, tcpin:, /dev/tty...[,BAUD]) as MAVSDK's."""
    if "://" in url:
        return url
    if url.startswith("/dev/") or url.startswith("COM"):
        dev, _, baud = url.partition(",")
        return f"serial://{dev}:{baud or 57600}"
    scheme, _, rest = url.partition(":")
    scheme = {"udp": "udpin", "tcp": "tcpout"}.get(scheme, scheme)
    host, _, port = rest.rpartition(":")
    if scheme == "udpin" and not host:
        host = "0.0.0.0"  # MAVSDK rejects udpin://:PORT
    return f"{scheme}://{host}:{port}"


def _json_value(v: float) -> float | None:
    return v if math.isfinite(v) else None  # MavlinkDirect's JSON has no NaN: null is sent as NaN


class DirectMessage:
    """A MavlinkDirect message that reads like a pymavlink one."""

    def __init__(self, msg: MavlinkMessage):
        self._type = msg.message_name
        self._src = (msg.system_id, msg.component_id)
        fields = json.loads(msg.fields_json)
        fields.pop("message_name", None)
        self.__dict__.update(fields)

    def get_type(self) -> str:
        return self._type

    def get_srcSystem(self) -> int:  # noqa: N802 - pymavlink's name
        return self._src[0]

    def get_srcComponent(self) -> int:  # noqa: N802
        return self._src[1]

    def __repr__(self) -> str:
        fields = {k: v for k, v in self.__dict__.items() if not k.startswith("_")}
        return f"{self._type} {fields}"


class MavsdkLink:
    def __init__(self, cfg: Config, url: str | None = None):
        self.cfg = cfg
        self.url = url or cfg.link.url
        self.mavsdk_url = mavsdk_url(self.url)
        self.status = VehicleStatus(counters={
            "rx": 0, "bad_data": 0, "foreign": 0, "heartbeats": 0, "setpoints_sent": 0,
            "rejected_setpoints": 0, "odometry_sent": 0, "acks": 0, "send_errors": 0,
        })
        self.on_message = None  # optional callback(msg) for observers (flight log, TUI, --mocap vehicle)
        self._target = (cfg.vehicle.sysid, cfg.vehicle.compid)
        self._mavsdk: Mavsdk | None = None
        self._system = None
        self._offboard_now: Offboard | None = None
        self._direct_now: MavlinkDirect | None = None
        self._tasks: list[asyncio.Task] = []
        # MAVSDK's parameter client works through one request at a time: asked all at once, the later
        # ones spent their timeout queued behind the others (under load 7 of 8 timed out). One at a
        # time here, each with its whole timeout.
        self._param_turn = asyncio.Lock()
        self._loop: asyncio.AbstractEventLoop | None = None
        self.mavsdk_flight_mode = None  # MAVSDK's own reading of the mode (telemetry.FlightMode)
        self.attitude_q = None  # latest telemetry: Quaternion (w, x, y, z, timestamp_us), body FRD → NED
        self.position_velocity_ned = None  # latest telemetry: PositionVelocityNed (m, m/s)
        self._odo_cov = odometry_pose_covariance(cfg, None)

    # ---- lifecycle --------------------------------------------------------------------------
    async def connect(self) -> None:
        self._loop = asyncio.get_running_loop()
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        config.system_id, config.component_id = self.cfg.link.gcs_sysid, self.cfg.link.gcs_compid
        self._mavsdk = Mavsdk(config)
        try:
            await self._mavsdk.add_any_connection(self.mavsdk_url)
        except MavsdkConnectionError as exc:
            raise ConfigError(f"vehicle URL {self.url!r}: MAVSDK cannot open {self.mavsdk_url!r} ({exc})") from None
        timeout = self.cfg.link.heartbeat_timeout_s
        try:
            system = await asyncio.wait_for(self._wait_for_vehicle(), timeout)
        except asyncio.TimeoutError:
            raise TimeoutError(f"no heartbeat from vehicle sysid {self._target[0]} on {self.url} "
                               f"within {timeout:.0f} s (MAVSDK {self.mavsdk_url})") from None
        self._system = system
        self._action = ActionAsync(system)
        self._param = ParamAsync(system)
        self._telemetry = TelemetryAsync(system)
        self._direct = MavlinkDirectAsync(system)
        # The core System the asyncio wrapper holds, for the two plugins used synchronously. Offboard is
        # only used that way: every plugin instance keeps its own setpoint, and start() needs the one
        # set_attitude_rate() fed (it answers NO_SETPOINT_SET on a fresh instance).
        raw = system._system
        self._offboard_now = Offboard(raw)
        self._direct_now = MavlinkDirect(raw)
        self.status.connected = True
        self._spawn(self._tap_messages())
        self._spawn(self._follow(self._telemetry.subscribe_armed(), self._on_armed))
        self._spawn(self._follow(self._telemetry.subscribe_landed_state(), self._on_landed_state))
        self._spawn(self._follow(self._telemetry.subscribe_flight_mode(), self._on_flight_mode))
        self._spawn(self._follow(self._telemetry.subscribe_attitude_quaternion(), self._on_attitude))
        self._spawn(self._follow(self._telemetry.subscribe_position_velocity_ned(), self._on_position))
        # the first heartbeat after the tap is up fills custom mode and system status
        deadline = time.monotonic() + timeout
        while self.status.counters["heartbeats"] == 0 and time.monotonic() < deadline:
            await asyncio.sleep(SYSTEM_POLL_S)

    async def _wait_for_vehicle(self):
        while True:
            for system in await self._mavsdk.get_systems():
                if await system.get_system_id() == self._target[0] and await system.is_connected() \
                        and await system.has_autopilot():
                    return system
            await asyncio.sleep(SYSTEM_POLL_S)

    def close(self) -> None:
        for task in self._tasks:
            task.cancel()
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None

    def _spawn(self, coro) -> None:
        self._tasks.append(asyncio.create_task(coro))

    # ---- receiving --------------------------------------------------------------------------
    async def _follow(self, stream, apply) -> None:
        async for value in stream:
            apply(value)

    def _on_armed(self, armed: bool) -> None:
        self.status.armed = bool(armed)

    def _on_landed_state(self, state) -> None:
        try:
            self.status.landed_state = LandedState(int(state))  # MAVSDK's enum has MAV_LANDED_STATE's numbers
        except ValueError:
            self.status.landed_state = LandedState.UNDEFINED

    def _on_flight_mode(self, mode) -> None:
        self.mavsdk_flight_mode = mode

    def _on_attitude(self, q) -> None:
        self.attitude_q = q

    def _on_position(self, pv) -> None:
        self.position_velocity_ned = pv

    async def _tap_messages(self) -> None:
        async for raw in self._direct.subscribe_message(""):
            counters = self.status.counters
            counters["rx"] += 1
            if (raw.system_id, raw.component_id) != self._target:
                counters["foreign"] += 1
                continue
            try:
                msg = DirectMessage(raw)
            except (ValueError, TypeError):
                counters["bad_data"] += 1
                continue
            self.status.last_rx_t_s = time.monotonic()
            kind = msg.get_type()
            if kind == "HEARTBEAT":
                self._on_heartbeat(msg)
            elif kind == "COMMAND_ACK":
                counters["acks"] += 1
            if self.on_message is not None:
                self.on_message(msg)

    def _on_heartbeat(self, msg: DirectMessage) -> None:
        st = self.status
        st.connected = True
        st.heartbeat_t_s = time.monotonic()
        st.custom_mode = int(msg.custom_mode)
        st.flight_mode = px4.mode_name(st.custom_mode)
        st.system_status = int(msg.system_status)
        if st.counters["heartbeats"] == 0:  # before MAVSDK's armed telemetry has said anything
            st.armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        st.counters["heartbeats"] += 1

    # ---- sending ----------------------------------------------------------------------------
    def send(self, cmd: Command, pose: Pose | None = None) -> bool:
        """The setpoint through MAVSDK's offboard plugin, then `pose` (if given) through
        MAVLink Direct: two separate sends, MAVSDK has no way to put them in one datagram."""
        sent = self._send_setpoint(cmd)
        if pose is not None:
            self.send_pose(pose)
        return sent

    def _send_setpoint(self, cmd: Command) -> bool:
        values = (cmd.thrust_norm, *cmd.rates_frd_rad_s)
        # the last line of defence: nothing non-finite or out of range ever reaches the autopilot
        if not all(math.isfinite(v) for v in values) or not 0.0 <= cmd.thrust_norm <= 1.0:
            self.status.counters["rejected_setpoints"] += 1
            return False
        if self._offboard_now is None:
            return False  # not connected yet: the runtime ticks from the first pose on
        p, q, r = (math.degrees(float(v)) for v in cmd.rates_frd_rad_s)
        try:
            self._offboard_now.set_attitude_rate(AttitudeRate(p, q, r, float(cmd.thrust_norm)))
        except OffboardError:
            self.status.counters["send_errors"] += 1
            return False
        self.status.counters["setpoints_sent"] += 1
        return True

    def send_pose(self, pose: Pose) -> None:
        if self._direct_now is None:
            return
        p, q = pose.position_ned_m, pose.q_frd_to_ned
        # the capture time on the monotonic clock, as the pymavlink link stamps it: MAVSDK's core keeps
        # its time on std::chrono::steady_clock (CLOCK_MONOTONIC on Linux), so if it answers PX4's
        # TIMESYNC the two agree; if nobody answers, PX4 stamps the pose on arrival
        fields = {
            "time_usec": int(pose.t_s * 1e6), "frame_id": MAV_FRAME_LOCAL_NED, "child_frame_id": MAV_FRAME_BODY_FRD,
            "x": float(p[0]), "y": float(p[1]), "z": float(p[2]), "q": [float(v) for v in q],
            "vx": None, "vy": None, "vz": None, "rollspeed": None, "pitchspeed": None, "yawspeed": None,
            "pose_covariance": self._odo_cov, "velocity_covariance": [None] * 21,
            "reset_counter": 0, "estimator_type": MAV_ESTIMATOR_TYPE_VISION, "quality": 100,
        }
        message = MavlinkMessage("ODOMETRY", self.cfg.link.gcs_sysid, self.cfg.link.gcs_compid, *self._target,
                                 json.dumps(fields))
        try:
            self._direct_now.send_message(message)
        except MavlinkDirectError:
            self.status.counters["send_errors"] += 1
            return
        self.status.counters["odometry_sent"] += 1

    async def command(self, command: int, *params: float) -> int | None:
        """COMMAND_LONG through MavlinkDirect (MAVSDK retries); the MAV_RESULT of its ACK, or None."""
        p = [_json_value(float(v)) for v in params] + [0.0] * (7 - len(params))
        fields = {"target_system": self._target[0], "target_component": self._target[1], "command": command,
                  "confirmation": 0, **{f"param{i + 1}": v for i, v in enumerate(p)}}
        message = MavlinkMessage("COMMAND_LONG", self.cfg.link.gcs_sysid, self.cfg.link.gcs_compid, *self._target,
                                 json.dumps(fields))
        try:
            ack = await self._direct.send_command(message)
            return int(json.loads(ack.fields_json)["result"])
        except (MavlinkDirectError, KeyError, ValueError):
            return None

    async def _try(self, call) -> bool:
        try:
            await call()
            return True
        except ActionError:
            return False

    async def arm(self) -> bool:
        ok = await self._try(self._action.arm)
        if ok:  # MAVSDK's armed telemetry will say so too, with the next heartbeat
            self.status.armed = True
        return ok

    async def disarm(self, force: bool = False) -> bool:
        ok = await self._try(self._action.kill if force else self._action.disarm)
        if ok:
            self.status.armed = False
        return ok

    async def set_offboard(self) -> bool:
        try:
            # on the plugin instance that has the setpoint: each Offboard instance has its own
            await self._loop.run_in_executor(None, self._offboard_now.start)
            return True
        except OffboardError:
            return False

    async def land(self) -> bool:
        return await self._try(self._action.land)

    async def read_param(self, name: str, timeout_s: float = 3.0) -> float | None:
        async with self._param_turn:
            try:
                return float(await asyncio.wait_for(self._param.get_param_float(name), timeout_s))
            except (ParamError, asyncio.TimeoutError):
                return None

    async def set_param(self, name: str, value: float, timeout_s: float = 3.0) -> bool:
        async with self._param_turn:
            try:
                await asyncio.wait_for(self._param.set_param_float(name, float(value)), timeout_s)
                return True
            except (ParamError, asyncio.TimeoutError):
                return False
