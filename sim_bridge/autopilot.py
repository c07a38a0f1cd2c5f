"""A model of PX4's commander, land detector and AUTO flight; pure and clock-injected, no sockets.

Modes are PX4 custom modes, `custom_mode = (main << 16) | (sub << 24)`: OFFBOARD (main 6) passes the
ground station's body-rate + thrust setpoints through; AUTO.LOITER (main 4, sub 3; the boot mode)
and AUTO.LAND (main 4, sub 6) are flown by a small onboard position/attitude controller on the
vehicle's own estimate (here the true state, as PX4's EKF would give it), which scales its thrust by
a hover-thrust estimate learned in flight (PX4's mc_hover_thrust_estimator, MPC_USE_HTE = 1: from
MPC_THR_HOVER when landed, within +-HTE_THR_RANGE of it). Frames: world NED, body FRD.
Command results follow PX4's commander (src/modules/commander/Commander.cpp): a refused arm, disarm
or mode switch is MAV_RESULT_TEMPORARILY_REJECTED.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from pymavlink.dialects.v20 import common as mavlink
from scipy.spatial.transform import Rotation

from sim_bridge.dynamics import GRAVITY_M_S2
from sim_bridge.params import AutopilotParams, Px4Params

MAIN_MODE_AUTO = 4
MAIN_MODE_OFFBOARD = 6
SUB_MODE_AUTO_LOITER = 3
SUB_MODE_AUTO_LAND = 6
KILL_MAGIC = 21196  # COMPONENT_ARM_DISARM param2 that forces a disarm, even in the air

# PX4 wants an offboard stream faster than 2 Hz, running for a while, before it enters OFFBOARD.
STREAM_MAX_GAP_S = 0.5
STREAM_MIN_AGE_S = 1.0
AUTOPILOT_RATE_HZ = 250.0
# PX4's MC land detector: ground contact 0.35 s, then maybe-landed 0.25 s, then landed 0.3 s.
LANDED_TRIGGER_S = 0.9

# Onboard AUTO controller: position loop ~1.2 rad/s, attitude loop 6 rad/s, tilt <= 0.35 rad.
KP_XY_S2 = 1.5
KD_XY_S = 2.2
KP_Z_S2 = 2.0
KD_Z_S = 2.8
KI_Z_S3 = 0.8
KI_VZ_S2 = 1.5
INTEGRAL_LIMIT_M_S2 = 2.0
K_ATTITUDE_S = 6.0
MAX_TILT_RAD = 0.35
MAX_THRUST_NORM = 0.9
RATE_LIMIT_RAD_S = 3.0
# Hover thrust estimator: the thrust that would hold the weight, low-passed while in the air.
HTE_TIME_CONSTANT_S = 1.0
HTE_THR_RANGE = 0.2  # PX4's HTE_THR_RANGE: the estimate stays within MPC_THR_HOVER +- this
HTE_MAX_ACCEL_M_S2 = 3.0  # a vertical acceleration beyond this is not hovering: not learned from


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # np.cross costs ~50 us on 3-vectors; this runs at the autopilot rate.
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _param_int(value: float, default: int = 0) -> int:
    """A COMMAND_LONG parameter as an integer. Senders may fill the parameters a command does not use
    with NaN (MAVSDK does, e.g. COMPONENT_ARM_DISARM param2); like PX4, such a value counts as unset."""
    return round(value) if math.isfinite(value) else default


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """PX4's HEARTBEAT custom_mode for a main and sub mode."""
    return (main_mode << 16) | (sub_mode << 24)


@dataclass(frozen=True)
class EstimatedState:
    """What the autopilot knows of itself: world NED position/velocity, R body FRD -> world NED."""

    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    r_frd_to_ned: np.ndarray
    on_ground: bool
    accel_down_m_s2: float  # vertical acceleration, world NED z (down positive)
    thrust_axis_down: float  # R[2, 2]: the share of body -z thrust that points up (cos of the tilt)


class ActuatorCommand(NamedTuple):
    """Normalized collective thrust and body-rate command (FRD, rad/s); rates None = motors off.

    Immutable; a NamedTuple rather than a frozen dataclass because one is made per setpoint."""

    thrust_norm: float
    rate_cmd_frd_rad_s: tuple[float, float, float] | None


MOTORS_OFF = ActuatorCommand(0.0, None)


class Autopilot:
    """PX4 commander behaviour: modes, arming, offboard-loss failsafe, landing and auto-disarm."""

    def __init__(self, px4: Px4Params, params: AutopilotParams) -> None:
        self.params = params
        self.px4: dict[str, float | int] = dataclasses.asdict(px4)
        self.armed = False
        self.main_mode = MAIN_MODE_AUTO
        self.sub_mode = SUB_MODE_AUTO_LOITER
        self.in_failsafe = False
        self.landed = True
        self.taken_off_since_arming = False
        self._landed_since_s = 0.0
        self._maybe_landed_since_s: float | None = None
        self._setpoint = ActuatorCommand(0.0, (0.0, 0.0, 0.0))
        self._last_setpoint_s: float | None = None
        self._stream_start_s = 0.0
        self._thrust_cmd_norm = 0.0
        self._last_update_s: float | None = None
        self._hold_position_ned_m: np.ndarray | None = None
        self._hold_yaw_rad = 0.0
        self._integral_z_m_s2 = 0.0
        self.hover_thrust_estimate = float(px4.MPC_THR_HOVER)

    # --- status -------------------------------------------------------------------------------
    @property
    def custom_mode(self) -> int:
        return px4_custom_mode(self.main_mode, self.sub_mode if self.main_mode == MAIN_MODE_AUTO else 0)

    @property
    def system_status(self) -> int:
        if not self.armed:
            return mavlink.MAV_STATE_STANDBY
        return mavlink.MAV_STATE_CRITICAL if self.in_failsafe else mavlink.MAV_STATE_ACTIVE

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE as PX4 reports it (TAKEOFF only exists for AUTO.TAKEOFF, not modelled)."""
        if self.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.main_mode == MAIN_MODE_AUTO and self.sub_mode == SUB_MODE_AUTO_LAND:
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    @property
    def maybe_landed(self) -> bool:
        """Landed, or on the way to it (on the floor with no thrust): PX4's rate controller freezes
        its integrator then (MulticopterRateControl: `_maybe_landed || _landed`)."""
        return self.landed or self._maybe_landed_since_s is not None

    def streaming(self, t_s: float) -> bool:
        """True when setpoints have come faster than 2 Hz for at least STREAM_MIN_AGE_S."""
        if self._last_setpoint_s is None or t_s - self._last_setpoint_s > STREAM_MAX_GAP_S:
            return False
        return t_s - self._stream_start_s >= STREAM_MIN_AGE_S

    # --- inputs -------------------------------------------------------------------------------
    def on_setpoint(self, t_s: float, thrust_norm: float | None, rate_cmd_frd_rad_s: Sequence[float]) -> None:
        """An offboard body-rate setpoint (FRD, rad/s) and normalized thrust (None: keep the last)."""
        last_s = self._last_setpoint_s
        if last_s is None or t_s - last_s > STREAM_MAX_GAP_S:
            self._stream_start_s = t_s
        self._last_setpoint_s = t_s
        thrust = self._setpoint.thrust_norm if thrust_norm is None else min(max(float(thrust_norm), 0.0), 1.0)
        p, q, r = rate_cmd_frd_rad_s
        self._setpoint = ActuatorCommand(thrust, (float(p), float(q), float(r)))

    def command(self, t_s: float, command_id: int, params: Sequence[float]) -> int | None:
        """Handle a MAV_CMD (params 1..7); return its MAV_RESULT, or None if not a commander command."""
        if command_id == mavlink.MAV_CMD_DO_SET_MODE:
            return self._set_mode(t_s, _param_int(params[0]), _param_int(params[1]), _param_int(params[2]))
        if command_id == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(t_s, _param_int(params[0], -1), _param_int(params[1]) == KILL_MAGIC)
        if command_id == mavlink.MAV_CMD_NAV_LAND:
            self._enter_mode(MAIN_MODE_AUTO, SUB_MODE_AUTO_LAND)
            return mavlink.MAV_RESULT_ACCEPTED
        return None

    def _enter_mode(self, main_mode: int, sub_mode: int) -> None:
        if (main_mode, sub_mode) != (self.main_mode, self.sub_mode):
            self._hold_position_ned_m = None  # AUTO modes hold where they were entered
        self.main_mode, self.sub_mode = main_mode, sub_mode
        self.in_failsafe = False

    def _set_mode(self, t_s: float, base_mode: int, main_mode: int, sub_mode: int) -> int:
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        if main_mode == MAIN_MODE_OFFBOARD:
            if not self.streaming(t_s):
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            self._enter_mode(MAIN_MODE_OFFBOARD, 0)
            return mavlink.MAV_RESULT_ACCEPTED
        if main_mode == MAIN_MODE_AUTO and sub_mode in (SUB_MODE_AUTO_LOITER, SUB_MODE_AUTO_LAND):
            self._enter_mode(MAIN_MODE_AUTO, sub_mode)
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_TEMPORARILY_REJECTED

    def _arm_disarm(self, t_s: float, action: int, forced: bool) -> int:
        if action == 1:
            if self.armed:
                return mavlink.MAV_RESULT_ACCEPTED
            offboard_without_stream = self.main_mode == MAIN_MODE_OFFBOARD and not self.streaming(t_s)
            in_land = self.main_mode == MAIN_MODE_AUTO and self.sub_mode == SUB_MODE_AUTO_LAND
            if offboard_without_stream or in_land:
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            self.armed = True
            self.taken_off_since_arming = False
            self._landed_since_s = t_s
            self._hold_position_ned_m = None
            return mavlink.MAV_RESULT_ACCEPTED
        if action == 0:
            if self.armed and not (forced or self.landed):
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            self._disarm()
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_DENIED

    def _disarm(self) -> None:
        self.armed = False
        self.in_failsafe = False

    # --- the loop -----------------------------------------------------------------------------
    def update(self, t_s: float, est: EstimatedState) -> ActuatorCommand:
        """Run one autopilot cycle at time t_s; return what the motors and rate loop should do."""
        dt_s = 1.0 / AUTOPILOT_RATE_HZ if self._last_update_s is None else min(max(t_s - self._last_update_s, 0.0), 0.1)
        self._last_update_s = t_s
        self._check_offboard_loss(t_s)
        if not self.armed:
            cmd = MOTORS_OFF
        elif self.main_mode == MAIN_MODE_OFFBOARD:
            cmd = self._setpoint
        elif self.sub_mode == SUB_MODE_AUTO_LAND:
            cmd = self._idle() if est.on_ground else self._hold(est, dt_s, descend_m_s=self.params.land_speed_m_s)
        else:
            cmd = self._loiter(est, dt_s)
        self._thrust_cmd_norm = cmd.thrust_norm
        self._detect_landing(t_s, est)
        self._estimate_hover_thrust(est, dt_s)
        self._auto_disarm(t_s)
        return MOTORS_OFF if not self.armed else cmd

    def _estimate_hover_thrust(self, est: EstimatedState, dt_s: float) -> None:
        """In the air, the thrust that would hover is thrust x cos(tilt) x g / (g - a_down)."""
        believed = self.px4["MPC_THR_HOVER"]
        if not self.armed or self.landed:
            self.hover_thrust_estimate = believed
            return
        a_down = est.accel_down_m_s2
        if abs(a_down) > HTE_MAX_ACCEL_M_S2 or est.on_ground:
            return
        hover = self._thrust_cmd_norm * est.thrust_axis_down * GRAVITY_M_S2 / (GRAVITY_M_S2 - a_down)
        hover = min(max(hover, believed - HTE_THR_RANGE), believed + HTE_THR_RANGE)
        self.hover_thrust_estimate += dt_s / (HTE_TIME_CONSTANT_S + dt_s) * (hover - self.hover_thrust_estimate)

    def _check_offboard_loss(self, t_s: float) -> None:
        if not (self.armed and self.main_mode == MAIN_MODE_OFFBOARD):
            return
        if self._last_setpoint_s is not None and t_s - self._last_setpoint_s <= self.px4["COM_OF_LOSS_T"]:
            return
        action = self.px4["COM_OBL_RC_ACT"]
        self._enter_mode(MAIN_MODE_AUTO, SUB_MODE_AUTO_LAND if action == 4 else SUB_MODE_AUTO_LOITER)
        self.in_failsafe = True

    def _detect_landing(self, t_s: float, est: EstimatedState) -> None:
        if not self.armed:
            self.landed = True  # PX4's land detector reports landed whenever disarmed
            self._maybe_landed_since_s = None
            return
        if not (est.on_ground and self._thrust_cmd_norm <= self.params.landed_thrust_norm):
            self._maybe_landed_since_s = None
            if self.landed:
                self.landed = False
                self.taken_off_since_arming = True
            return
        if self._maybe_landed_since_s is None:
            self._maybe_landed_since_s = t_s
        if not self.landed and t_s - self._maybe_landed_since_s >= LANDED_TRIGGER_S:
            self.landed = True
            self._landed_since_s = t_s

    def _auto_disarm(self, t_s: float) -> None:
        if not (self.armed and self.landed):
            return
        timeout_s = self.px4["COM_DISARM_LAND"] if self.taken_off_since_arming else self.px4["COM_DISARM_PRFLT"]
        if timeout_s > 0.0 and t_s - self._landed_since_s >= timeout_s:
            self._disarm()

    # --- onboard AUTO controller --------------------------------------------------------------
    def _idle(self) -> ActuatorCommand:
        return ActuatorCommand(self.params.idle_thrust_norm, (0.0, 0.0, 0.0))

    def _loiter(self, est: EstimatedState, dt_s: float) -> ActuatorCommand:
        if self._hold_position_ned_m is None:
            self._start_hold(est)
        # Held on the floor (armed in Hold before take-off): props idle, it stays down.
        on_floor_target = self._hold_position_ned_m[2] > -0.05
        if self.landed or (est.on_ground and on_floor_target):
            return self._idle()
        return self._hold(est, dt_s, descend_m_s=None)

    def _start_hold(self, est: EstimatedState) -> None:
        self._hold_position_ned_m = est.position_ned_m.copy()
        self._hold_yaw_rad = math.atan2(est.r_frd_to_ned[1, 0], est.r_frd_to_ned[0, 0])
        self._integral_z_m_s2 = 0.0

    def _hold(self, est: EstimatedState, dt_s: float, descend_m_s: float | None) -> ActuatorCommand:
        """Hold x, y (and z, or descend at descend_m_s) with yaw fixed: thrust + body-rate command."""
        if self._hold_position_ned_m is None:
            self._start_hold(est)
        error_m = self._hold_position_ned_m - est.position_ned_m
        v = est.velocity_ned_m_s
        accel = np.empty(3)
        accel[:2] = KP_XY_S2 * error_m[:2] - KD_XY_S * v[:2]
        if descend_m_s is None:
            self._integral_z_m_s2 += KI_Z_S3 * error_m[2] * dt_s
            accel_z = KP_Z_S2 * error_m[2] - KD_Z_S * v[2]
        else:
            self._integral_z_m_s2 += KI_VZ_S2 * (descend_m_s - v[2]) * dt_s
            accel_z = KD_Z_S * (descend_m_s - v[2])
        self._integral_z_m_s2 = min(max(self._integral_z_m_s2, -INTEGRAL_LIMIT_M_S2), INTEGRAL_LIMIT_M_S2)
        accel[2] = accel_z + self._integral_z_m_s2

        # Specific thrust wanted (NED): thrust must supply accel - g e3; keep it upward and tilt-limited.
        thrust_vec = accel - np.array([0.0, 0.0, GRAVITY_M_S2])
        thrust_vec[2] = min(thrust_vec[2], -0.3 * GRAVITY_M_S2)
        horizontal = math.hypot(thrust_vec[0], thrust_vec[1])
        max_horizontal = -thrust_vec[2] * math.tan(MAX_TILT_RAD)
        if horizontal > max_horizontal:
            thrust_vec[:2] *= max_horizontal / horizontal
        body_z_des = -thrust_vec / np.linalg.norm(thrust_vec)

        # Collective along the current body -z, scaled by the hover thrust estimated in flight.
        specific_thrust = float(thrust_vec @ -est.r_frd_to_ned[:, 2])
        thrust_norm = self.hover_thrust_estimate * max(specific_thrust, 0.0) / GRAVITY_M_S2
        thrust_norm = min(max(thrust_norm, self.params.idle_thrust_norm), MAX_THRUST_NORM)

        heading = np.array([math.cos(self._hold_yaw_rad), math.sin(self._hold_yaw_rad), 0.0])
        body_y_des = _cross(body_z_des, heading)
        body_y_des /= np.linalg.norm(body_y_des)
        body_x_des = _cross(body_y_des, body_z_des)
        r_des = np.column_stack((body_x_des, body_y_des, body_z_des))
        # The body must turn by R^T R_des (expressed in the body frame) to reach R_des.
        error_rad = Rotation.from_matrix(est.r_frd_to_ned.T @ r_des, assume_valid=True).as_rotvec()
        rates = np.clip(K_ATTITUDE_S * error_rad, -RATE_LIMIT_RAD_S, RATE_LIMIT_RAD_S)
        return ActuatorCommand(thrust_norm, (float(rates[0]), float(rates[1]), float(rates[2])))

    # --- parameters ---------------------------------------------------------------------------
    def get_param(self, name: str) -> float | int | None:
        return self.px4.get(name)

    def set_param(self, name: str, value: float | int) -> None:
        """Set an already validated PX4 parameter (see params.validate_value)."""
        if name not in self.px4:
            raise KeyError(name)
        self.px4[name] = value
