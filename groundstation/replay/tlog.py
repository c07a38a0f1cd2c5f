"""A .tlog as the loop's inputs, as far as it carries them (docs/replay.md: what that is and is not).

The .tlog holds every MAVLink frame the ground station sent and accepted, each with its UNIX time:
  clock      our TIMESYNC requests carry time.monotonic_ns() and are logged as they are sent: their
             median difference maps the .tlog's UNIX times onto the flight's monotonic clock
  ticks      each SET_ATTITUDE_TARGET we sent is a tick at its log time, with its thrust and body
             rates (float32: what the vehicle got) as the command sent; the ODOMETRY logged right
             after it is the pose that tick fused (forward_odometry: t_s from time_usec, position
             and attitude float32). An ODOMETRY without a setpoint before it: a tick that sent nothing
  vehicle    armed (HEARTBEAT) and landed_state (EXTENDED_SYS_STATE) as of each tick; silence beyond
             [safety] link_lost_s is a link loss, a disarm while flying lands the loop
  at connect MPC_THR_HOVER, THR_MDL_FAC, SIH_MASS as the vehicle answered, adopted as the runtime
             does (vehicle_params.adoption) before our first COMMAND_LONG
  take-off   when the vehicle accepts our arm (COMMAND_ACK of MAV_CMD_COMPONENT_ARM_DISARM)
  landing    not in it: inferred as the start of the final descent to the first idle setpoint (the
             poses' vertical speed), when the vehicle was still in OFFBOARD then
  IMU        HIGHRES_IMU on the vehicle's clock, mapped through the TIMESYNC replies as the link does
It does not hold the config (the replay's --config/--set are the flight's config), the operator's
hold, tuning and resume, the poses' arrival times (taken as their tick's), nor any float64 value.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from groundstation import flightlog
from groundstation.config import Config, SwitchingConfig
from groundstation.estimation import ImuSample
from groundstation.identification import vehicle_params
from groundstation.link import px4
from groundstation.link.timesync import VehicleClock
from groundstation.mocap.clock import RemoteClock
from groundstation.replay.engine import Run
from groundstation.replay.inputlog import OUTCOME_NONE, OUTCOME_SENT, Call, Imu, Inputs, RecordedVehicle, Tick
from groundstation.types import Command, LandedState, Pose

MAV_CMD_COMPONENT_ARM_DISARM, MAV_RESULT_ACCEPTED = 400, 0
DESCENT_SPEED_M_S = 0.03  # the poses' downward speed above which the vehicle is taken as landing
SPEED_WINDOW_S = 0.2  # the poses' vertical speed is measured over this
LANDING_SEARCH_S = 10.0  # the descent is looked for this long before the touchdown
NOISE_FLOOR_LINE = re.compile(r"force noise floor (\d+(?:\.\d+)?) N")
NAN3 = (math.nan, math.nan, math.nan)


class TlogError(ValueError):
    """A .tlog that holds no replayable flight: the message says what is missing."""


@dataclass
class _Frame:
    index: int  # 1-based, in the file
    t_s: float  # on the flight's monotonic clock
    msg: object
    ours: bool


def read(path: str | Path, cfg: Config, flown: SwitchingConfig) -> tuple[Inputs, Run | None, str]:
    """(the loop's inputs the .tlog carries, with `cfg` as the loop's config; the recorded side from
    the flight CSV beside it if there is one, judged with the switching it was `flown` with; a line
    saying what was found)."""
    path = Path(path)
    frames = _frames(path, cfg)
    builder = _Builder(cfg, frames)
    records = [Call(0, "__init__", (cfg,), {})] + builder.run()
    inputs = Inputs(path, records, None)
    return inputs, _recorded_beside(path, flown), builder.summary()


def _frames(path: Path, cfg: Config) -> list[_Frame]:
    from pymavlink import mavutil

    try:
        conn = mavutil.mavlink_connection(str(path), dialect="common")
    except OSError as exc:
        raise TlogError(f"{path}: {exc.strerror or exc}") from None
    ours_id, vehicle_id = (cfg.link.gcs_sysid, cfg.link.gcs_compid), (cfg.vehicle.sysid, cfg.vehicle.compid)
    raw = []
    index = 0
    while (msg := conn.recv_msg()) is not None:
        index += 1
        if msg.get_type() == "BAD_DATA":
            continue
        source = (msg.get_srcSystem(), msg.get_srcComponent())
        if source in (ours_id, vehicle_id):
            raw.append((index, msg._timestamp, msg, source == ours_id))
    conn.close()
    offsets = [unix - msg.ts1 * 1e-9 for _, unix, msg, ours in raw
               if ours and msg.get_type() == "TIMESYNC" and msg.tc1 == 0]
    if not offsets:
        raise TlogError(f"{path}: no TIMESYNC request of ours (sysid {ours_id[0]}): the .tlog's times cannot be "
                        "put on the flight's clock")
    offset = float(np.median(offsets))
    frames = [_Frame(i, unix - offset, msg, ours) for i, unix, msg, ours in raw]
    if not any(f.ours and f.msg.get_type() == "ODOMETRY" for f in frames):
        raise TlogError(f"{path}: no ODOMETRY sent: the poses are not in this .tlog (flown with [link] "
                        "forward_odometry = false, or on --mocap vehicle)")
    return frames


class _Builder:
    def __init__(self, cfg: Config, frames: list[_Frame]):
        self.cfg = cfg
        self.frames = frames
        self.armed, self.landed = False, LandedState.UNDEFINED
        self.params: dict[str, float | None] = dict.fromkeys(vehicle_params.NAMES)
        self.adopted = False
        self.arming = False
        self.took_off_s: float | None = None
        self.landed_by_vehicle = False
        self.last_rx_s: float | None = None
        self.silent = False
        self.clock, self.imu_clock = VehicleClock(), RemoteClock()
        self.records: list = []
        self.poses = 0
        self.land_s = self._landing()
        self.landing = False

    def summary(self) -> str:
        ticks = sum(1 for r in self.records if type(r) is Tick)
        imu = sum(1 for r in self.records if type(r) is Imu)
        t0 = next((r.now_s for r in self.records if type(r) is Tick), 0.0)

        def at(t):
            return "none" if t is None else f"{t - t0:.2f} s"

        return (f"{ticks} ticks ({self.poses} with a pose), {imu} IMU samples, take-off at {at(self.took_off_s)}, "
                f"landing inferred at {at(self.land_s)}")

    def run(self) -> list:
        frames = self.frames
        i = 0
        while i < len(frames):
            f = frames[i]
            kind = f.msg.get_type()
            if f.ours:
                if kind == "SET_ATTITUDE_TARGET":
                    after = frames[i + 1] if i + 1 < len(frames) else None
                    pose = after if after is not None and after.ours and after.msg.get_type() == "ODOMETRY" else None
                    self._tick(f, pose, f.msg)
                    i += pose is not None
                elif kind == "ODOMETRY":
                    self._tick(f, f, None)
                elif kind == "COMMAND_LONG":
                    self._adopt(f)
                    if f.msg.command == MAV_CMD_COMPONENT_ARM_DISARM and f.msg.param1 == 1:
                        self.arming = True
            else:
                self._vehicle(f, kind)
            i += 1
        return self.records

    def _call(self, f: _Frame, method: str, *args) -> None:
        self.records.append(Call(f.index, method, (f.t_s, *args), {}))

    def _adopt(self, f: _Frame) -> None:
        if not self.adopted:
            self.adopted = True
            for method, args in vehicle_params.adoption(self.params, self.cfg)[0]:
                self._call(f, method, *args)

    def _vehicle(self, f: _Frame, kind: str) -> None:
        msg = f.msg
        self.last_rx_s = f.t_s
        self.silent = False
        if kind == "HEARTBEAT":
            self.armed = bool(msg.base_mode & 128)  # MAV_MODE_FLAG_SAFETY_ARMED
            if self.took_off_s is not None and not self.armed and not self.landed_by_vehicle:
                self.landed_by_vehicle = True
                self._call(f, "landed_by_vehicle")
        elif kind == "EXTENDED_SYS_STATE":
            try:
                self.landed = LandedState(msg.landed_state)
            except ValueError:
                self.landed = LandedState.UNDEFINED
        elif kind == "PARAM_VALUE" and msg.param_id in self.params and not self.adopted:
            self.params[msg.param_id] = float(msg.param_value)
        elif kind == "COMMAND_ACK" and msg.command == MAV_CMD_COMPONENT_ARM_DISARM and self.arming:
            self.arming = False
            if msg.result == MAV_RESULT_ACCEPTED and self.took_off_s is None:
                self._adopt(f)
                self.took_off_s = f.t_s
                self.armed = True  # as the link takes the ack (the heartbeat says so up to a second later)
                self._call(f, "takeoff")
        elif kind == "TIMESYNC" and msg.tc1 != 0:
            self.clock.on_reply(msg.tc1, msg.ts1, int(f.t_s * 1e9))
        elif kind == "HIGHRES_IMU" and self.cfg.estimator.imu_fusion:
            accel = (msg.xacc, msg.yacc, msg.zacc)
            if all(math.isfinite(a) for a in accel):
                t_vehicle_s = msg.time_usec * 1e-6
                t_s = self.clock.to_local_s(t_vehicle_s)
                if t_s is None:  # not yet synced: the fastest arrivals, as the link does
                    t_s = self.imu_clock.to_local(t_vehicle_s, f.t_s)
                self.records.append(Imu(f.index, ImuSample(t_s, np.array(accel))))

    def _tick(self, f: _Frame, pose_frame: _Frame | None, setpoint) -> None:
        now = f.t_s
        if self.land_s is not None and not self.landing and now >= self.land_s:
            self.landing = True
            self._call(f, "land")
        if self.took_off_s is not None and self.last_rx_s is not None and not self.silent \
                and now - self.last_rx_s > self.cfg.safety.link_lost_s:
            self.silent = True
            self._call(f, "link_lost", f"nothing heard from the vehicle for {now - self.last_rx_s:.1f} s")
        pose = None
        if pose_frame is not None:
            m = pose_frame.msg
            pose = Pose(m.time_usec * 1e-6, np.array((m.x, m.y, m.z), float), np.array(m.q, float), "", now)
            self.poses += 1
        command = None
        if setpoint is not None:
            command = Command(now, float(setpoint.thrust), np.array(
                (setpoint.body_roll_rate, setpoint.body_pitch_rate, setpoint.body_yaw_rate), float))
        self.records.append(Tick(f.index, now, pose, RecordedVehicle(self.armed, self.landed),
                                 OUTCOME_SENT if command is not None else OUTCOME_NONE, command, "", NAN3, NAN3))

    def _landing(self) -> float | None:
        """When the loop was told to land: the start of the descent that ends at the first idle
        setpoint (the loop's touchdown) after the arm, if the vehicle was in OFFBOARD all the way."""
        t, z, idle = [], [], None
        armed_at = next((f.t_s for f in self.frames if not f.ours and f.msg.get_type() == "COMMAND_ACK"
                         and f.msg.command == MAV_CMD_COMPONENT_ARM_DISARM and f.msg.result == MAV_RESULT_ACCEPTED), None)
        if armed_at is None:
            return None
        for f in self.frames:
            kind = f.msg.get_type()
            if not f.ours and kind == "HEARTBEAT" and f.t_s > armed_at and idle is None \
                    and px4.mode_name(f.msg.custom_mode) != "OFFBOARD":
                return None  # the vehicle landed itself (AUTO.LAND): nothing for the loop to be told
            elif f.ours and kind == "ODOMETRY":
                t.append(f.t_s)
                z.append(f.msg.z)
            elif f.ours and kind == "SET_ATTITUDE_TARGET" and f.t_s > armed_at + 1.0 and idle is None \
                    and f.msg.thrust == 0.0 and t:
                idle = f.t_s
        if idle is None or len(t) < 3:
            return None
        t, z = np.array(t), np.array(z)
        lag = max(1, int(np.searchsorted(t, t[0] + SPEED_WINDOW_S)))
        sink = np.zeros(len(t))
        sink[lag:] = (z[lag:] - z[:-lag]) / (t[lag:] - t[:-lag])  # downward speed over the window before each pose
        before = np.flatnonzero((t > idle - LANDING_SEARCH_S) & (t < idle))
        if not before.size:
            return None
        i = int(before[np.argmax(sink[before])])  # in the descent, at its fastest
        while i > lag and sink[i] > DESCENT_SPEED_M_S:  # back to where the vehicle was not yet sinking
            i -= 1
        return float(t[i])


def _recorded_beside(path: Path, flown: SwitchingConfig) -> Run | None:
    """The flight CSV of the same stem (6 significant digits), and the noise floor its events
    file reports: the recorded side, when there is one."""
    csv = path.with_suffix(".csv")
    if not csv.exists():
        return None
    log = flightlog.read(csv)
    run = Run(np.array(log["t_s"]), np.array(log["mode"]),
              np.column_stack([log[c] for c in ("fx_n", "fy_n", "fz_n")]),
              np.column_stack([log[c] for c in ("xr_m", "yr_m", "zr_m")]),
              flown.threshold_n, flown.dwell_s)
    events = path.with_suffix(".events.txt")
    if events.exists():
        floors = NOISE_FLOOR_LINE.findall(events.read_text())
        run.noise_floor_n = float(floors[-1]) if floors else None
    return run
