"""ControlLoop: the pure, clock-injected core.  `step(pose, now, vehicle) -> Command`.

One tick: fuse the pose into the UKF, predict the state to `now` (latency compensation), run the
mission phase (take-off, calibration, hold, land), the switching rule and the admittance
controller, and turn the reference into thrust and body rates. No sockets, no clocks of its own:
the daemon, the TUI, the tests, the analysis and the benchmarks all drive this same object.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from groundstation import frames, tuning
from groundstation.config import Config
from groundstation.control import command_jerk, noise_floor, trajectory
from groundstation.control.admittance import Admittance
from groundstation.control.command_jerk import CommandJerk
from groundstation.control.position import PositionController, Reference, attitude_rates
from groundstation.control.switching import SwitchingRule
from groundstation.control.torque_compensation import TorqueCompensation
from groundstation.control.yaw_admittance import YawAdmittance
from groundstation.estimation import CommandHistory, ForceEstimator, ImuQueue, ImuSample
from groundstation.estimation.imu import merged
from groundstation.identification import flight_id
from groundstation.identification.hover import HoverTracker
from groundstation.identification.thrust_curve import ThrustCurve
from groundstation.mission import Descent, MinJerkMove, Ramp, TouchdownDetector
from groundstation.safety import Envelope, EstimatorWatch, PoseGate, RunawayGuard
from groundstation.types import Command, LandedState, Mode, Pose, VehicleStatus

GROUND_CLEARANCE_M = 0.10  # below this height the floor, not a hand, explains any force
SETTLE_S = 0.5  # after calibration, before the switching rule is trusted
# once the accelerometer is fused f̂ moves by what its measured bias got wrong (the bias is a 2 s
# mean of noisy residuals: ~0.02 N on a 1 kg vehicle), and in interaction any offset left in f̂
# moves the reference: the hold after the calibration measures that move (past its first
# IMU_SKIP_S) into the force offset
IMU_SETTLE_S, IMU_SKIP_S = 1.0, 0.25
# an accelerometer sample taken this shortly before a pose is fused at the pose's time, after the
# one predict there: one predict per tick instead of two (the estimator's costliest step). The
# sample is itself a mean over PX4's integration interval; measured in lockstep with the IMU out
# of phase with the mocap, felt M and D moved by under 1.5 % and f̂ on the plateaus no worse
IMU_AT_POSE_S = 0.010
# samples this close together are fused as their mean (estimation.imu.merged): HIGHRES_IMU at PX4's
# 200 Hz integration rate for one update per 100 Hz pose
IMU_MERGE_S = 0.0055
RATE_FIT_MIN_R2 = 0.6  # a rate-loop fit explaining less of the measured rates is not used
ON_TRAJECTORY_M, ON_TRAJECTORY_M_S = 0.002, 0.005  # K > 0: back on Λd, the spring's work is done
TAKEOFF_DONE_M = 0.2  # close enough to start calibrating: calibration removes the rest of the error
LIFTOFF_REF_HEIGHT_M = 0.2  # when the reference is this high and the vehicle still down, raise thrust
HOVER_SEARCH_PER_S = 0.1  # how fast the hover-thrust guess grows while the vehicle will not lift
FORCE_SETTLE_S = 0.3  # after lift-off, before the force estimate is read as thrust-model error
# A fleet takes off together, so its vehicles would end their identification moves on one tick and a
# worker would fit them all there (~2 ms each hot, 4-5 in a loaded worker: 16 of them held its ticks
# past the mocap coast); each sysid settles this much longer than the one before, a frame apart.
FIT_STAGGER_S, FIT_STAGGER_SLOTS = 0.01, 32
NOISE_SKIP_S = 0.5  # the start of the calibration, where the estimate still settles, is not noise
MIN_IMU_SAMPLES = 50  # accelerometer samples of the hover calibration it takes to measure their noise
MIN_ACCEL_SIGMA_M_S2 = 0.01  # a measured noise is never taken for less (a still, noiseless IMU in a test)
FAILSAFE_THRUST_OF_G = 0.95  # sinks at about 0.5 m/s²: from 1 m it touches down at ~1 m/s


@dataclass(frozen=True)
class LoopStatus:
    """A snapshot for the faces (TUI, daemon --json, flight log)."""

    t_s: float
    mode: Mode
    admittance_enabled: bool
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    reference_ned_m: np.ndarray
    reference_velocity_ned_m_s: np.ndarray
    desired_ned_m: np.ndarray  # Λd (the hold point, or the desired trajectory)
    desired_velocity_ned_m_s: np.ndarray
    force_ned_n: np.ndarray  # estimate with the calibrated offset removed: what the switching sees
    force_norm_n: float
    force_sigma_n: np.ndarray
    threshold_n: float
    dwell_s: float
    dwell_elapsed_s: float
    thrust_norm: float
    rates_frd_rad_s: np.ndarray
    hover_thrust: float
    estimator_healthy: bool
    nis: float
    pose_age_s: float
    poses_fused: int
    poses_rejected: int
    tilt_deg: float  # of the commanded thrust axis
    failsafe_reason: str
    noise_floor_n: float | None  # |f̂| the untouched vehicle held over a dwell (measured after calibration)
    safe_threshold_n: float | None  # the smallest switching threshold that noise allows
    admittance_note: str  # why the admittance is off, when the operator did not turn it off


class ControlLoop:
    def __init__(self, cfg: Config, sent: Callable[[Command | None], Command | None] | None = None):
        """`sent`: what the vehicle was sent, given what a tick decided (None: nothing); the
        estimator predicts with that. Flying, it is the decision itself; a replay
        (groundstation/replay) gives the commands the vehicle really got, whatever its own
        parameters decide."""
        self.cfg = cfg
        self._sent = sent
        self.estimator = ForceEstimator(cfg.vehicle, cfg.estimator)
        self.controller = PositionController(cfg.controller)
        self.admittance = Admittance(cfg.admittance)
        self.switching = SwitchingRule(cfg.switching)
        self.mode = Mode.IDLE
        self.admittance_enabled = True
        self.events: list[tuple[float, str]] = []  # (t_s, text); the runtime drains and logs them
        self.thrust = ThrustCurve(cfg.vehicle.hover_thrust)  # command → mass-normalized thrust
        self._torque_to_rate = cfg.vehicle.rate_time_constant_s / np.asarray(cfg.vehicle.inertia_kg_m2)
        self._command_jerk = CommandJerk(cfg.controller.jerk_feedforward_filter_s)
        self._jerk_on = False
        self._choose_jerk_feedforward(0.0, announce=True)
        self._torque_compensation = TorqueCompensation(cfg.controller.torque_compensation_time_constant_s,
                                                       cfg.controller.torque_compensation_max_rad_s)
        # f̂ in hover (world NED, N), which the switching rule and the admittance ignore; the position
        # loop goes on cancelling it: the poses say the vehicle needs it cancelled to hover where it
        # is (a tilt the model does not know; on PX4 SIH 0.2 N, which uncancelled left the hold
        # 0.09 m RMS off its point: 0.03 m cancelled)
        self.force_offset_ned_n = np.zeros(3)
        self._history = CommandHistory(cfg.vehicle.command_delay_s)
        self.imu = ImuQueue(cfg.estimator)  # accelerometer samples waiting for the pose after them
        self._imu_residuals: list[np.ndarray] = []  # in the hover calibration: the accelerometer's bias and noise
        self._imu_bias = np.zeros(3)  # body FRD m/s², measured in the hover calibration
        self._imu_trusted = False  # fused only once its bias and noise are measured
        self._imu_settle: list | None = None  # f̂ in the hold after calibration, once the IMU is fused
        self._est_t_s: float | None = None
        self._last_pose_t_s = -math.inf
        self._last_step_s: float | None = None
        self._ground_z = 0.0
        self._was_near_ground = True
        self._airborne_since: float | None = None  # the take-off's lift-off (its force estimate starts there)
        self._yaw = 0.0
        self._hold = np.zeros(3)
        self._braking = False
        self._speculating = False  # the reference yields to a crossing the switching rule is still timing
        self._return: MinJerkMove | None = None  # a crossing that was not a push: its offset from Λd back to 0
        self._trajectory = trajectory.from_config(cfg.trajectory)  # Λd, relative to the hold point
        self._trajectory_t0: float | None = None  # when Λd started (the first position hold)
        self._springing_back = False  # K > 0: after a push the spring takes the reference back onto Λd
        self._desired_now: Reference | None = None  # Λd of the last tick that flew one (the log's xd…)
        self._yaw_admittance = YawAdmittance(cfg.yaw) if cfg.yaw.admittance else None
        self._phase_t0 = 0.0
        self._ramp: Ramp | None = None
        self._descent: Descent | None = None
        self._touchdown: TouchdownDetector | None = None
        self._calib: list[tuple[float, np.ndarray, float]] = []  # (t_s, f̂ NED N, thrust_norm)
        self.noise_floor: noise_floor.NoiseFloor | None = None  # measured at the end of calibration
        self._ident: flight_id.IdentificationMove | None = None  # the identification move, while it flies
        self._ident_samples: flight_id.Samples | None = None
        self.identified: flight_id.Identified | None = None
        self.admittance_note = ""  # why the admittance is off, when something other than the operator turned it off
        self._calibrated_at: float | None = None
        self._last_cmd = Command.idle(0.0)
        self._tilt = 0.0
        self._nis = 0.0
        self._pred = None  # the last tick's latency-compensated state, and the filter's own
        self._est = None
        self.poses_fused = 0
        self.gate = PoseGate(cfg.safety)
        self.envelope = Envelope(cfg.safety)
        self._watch = EstimatorWatch(cfg.safety)
        self._guard = RunawayGuard(cfg.safety)
        self._estimator_bad_since: float | None = None
        self._paused = ""  # why the switching rule is not listening until |f̂| falls below the threshold
        self._gap_ticks = 0
        self.failsafe_reason = ""
        self.failsafe_action = ""

    # ---- operator / runtime requests -------------------------------------------------------
    def takeoff(self, now_s: float) -> bool:
        if self.mode not in (Mode.IDLE, Mode.LANDED) or self._est_t_s is None:
            return False
        st = self.estimator.predicted(now_s)
        self._ground_z = float(st.position_ned_m[2])
        self._was_near_ground = True
        self.envelope.set_floor(self._ground_z - self.cfg.mission.min_height_m)
        self._yaw = frames.yaw_of(st.q_frd_to_ned)
        goal = st.position_ned_m - np.array([0.0, 0.0, self.cfg.mission.takeoff_height_m])
        self._ramp = Ramp(now_s, st.position_ned_m, goal, self.cfg.mission.takeoff_speed_m_s, self._yaw)
        self.admittance.reset(st.position_ned_m)
        self._set_mode(now_s, Mode.TAKEOFF, f"take-off to {self.cfg.mission.takeoff_height_m:.2f} m")
        return True

    def land(self, now_s: float) -> bool:
        if self.mode in (Mode.IDLE, Mode.LANDED, Mode.LANDING):
            return False
        self.switching.reset()
        start = self.admittance.position_ned_m.copy()
        self._descent = Descent(now_s, start, self.cfg.mission.land_speed_m_s, self._yaw)
        self._touchdown = TouchdownDetector(self._ground_z)
        self._set_mode(now_s, Mode.LANDING, "landing")
        return True

    def hold(self, now_s: float, by: str = "operator") -> None:
        """Leave interaction and freeze the reference where it is (it brakes to a stop first); a
        crossing still being timed is dropped, and its reference returns to the hold point."""
        if self._speculating:  # never committed: back to the hold point
            self.switching.reset()
            self._speculating = False
            self._return_to_hold(now_s)
        elif self.mode == Mode.INTERACTION:
            self.switching.reset()
            self._braking = True
            self._set_mode(now_s, Mode.POSITION, f"hold ({by})")

    def set_admittance_enabled(self, now_s: float, enabled: bool) -> bool:
        """Arm or disarm the admittance; arming is refused (False, and a line why) while the
        measured force noise floor makes the switching threshold unsafe."""
        if enabled:
            verdict = self.noise_floor.verdict(self.switching.cfg.threshold_n) if self.noise_floor else None
            if verdict is not None:
                self.events.append((now_s, "admittance NOT enabled: " + verdict))
                return False
            self.admittance_note = ""
        self.admittance_enabled = enabled
        if not enabled:
            self.hold(now_s)
        self.events.append((now_s, f"admittance {'enabled' if enabled else 'disabled'}"))
        return True

    def retune(self, now_s: float, section: str, values: dict) -> tuple[bool, str]:
        """A live change of M, D, K, the threshold, the dwell or the controller's time constants,
        applied only if the near-hover analysis (and the noise floor) says it may fly; (applied, why not)."""
        new, why = tuning.live_change(self.cfg, section, values, self.noise_floor)
        if new is None:
            self.events.append((now_s, f"tuning [{section}] {values} {why}"))
            return False, why
        self.cfg = new
        self.admittance.set_params(new.admittance)
        self.switching.set_params(new.switching)
        if section == "controller":
            self.controller = PositionController(new.controller)
            self._command_jerk = CommandJerk(new.controller.jerk_feedforward_filter_s)
        self.events.append((now_s, f"tuning [{section}] {values} applied"))
        self._choose_jerk_feedforward(now_s)
        return True, ""

    @property
    def jerk_feedforward_on(self) -> bool:
        return self._jerk_on

    def _choose_jerk_feedforward(self, now_s: float, announce: bool = False) -> None:
        """`[controller] jerk_feedforward` for the mass and M now (command_jerk.wanted); said when it changes."""
        on, why = command_jerk.wanted(self.cfg.controller.jerk_feedforward, self.cfg.vehicle.mass_kg,
                                      self.cfg.admittance.mass_kg)
        if announce or on != self._jerk_on:
            self.events.append((now_s, why))
        if not on:
            self._command_jerk.reset()
        self._jerk_on = on

    @property
    def hover_thrust(self) -> float:
        return self.thrust.hover_thrust

    def set_hover_thrust(self, now_s: float, hover_thrust: float, source: str) -> None:
        self.thrust.set_hover(hover_thrust)
        self.events.append((now_s, f"hover thrust {hover_thrust:.3f} ({source})"))

    @property
    def mass_kg(self) -> float:
        return self.cfg.vehicle.mass_kg

    def set_mass(self, now_s: float, mass_kg: float, source: str) -> None:
        """The vehicle's mass, before flight: the estimator starts again with it from the next pose."""
        if self.mode not in (Mode.IDLE, Mode.LANDED):
            self.events.append((now_s, f"mass {mass_kg:.3f} kg ({source}) NOT applied: the vehicle is flying"))
            return
        self.cfg = self.cfg.replace("vehicle", mass_kg=mass_kg)
        self.estimator = ForceEstimator(self.cfg.vehicle, self.cfg.estimator)
        self._est_t_s = None
        self._pred = self._est = None
        self.events.append((now_s, f"mass {mass_kg:.3f} kg ({source})"))
        self._choose_jerk_feedforward(now_s)

    def set_thrust_model(self, now_s: float, px4_factor: float, source: str) -> None:
        """PX4's THR_MDL_FAC as the vehicle has it; until identified otherwise, taken as right."""
        self.thrust = ThrustCurve(self.thrust.hover_thrust, px4_factor)
        self.events.append((now_s, f"thrust curve: {self.thrust.describe()} ({source})"))

    def enter_failsafe(self, now_s: float, reason: str, action: str = "px4_land") -> None:
        """Land without trusting the pose: keep the vehicle level on the dead-reckoned attitude and
        sink slowly; with action "px4_land" the runtime also hands it to PX4's own AUTO.LAND,
        which overrides this as soon as it is accepted."""
        if self.mode not in (Mode.FAILSAFE, Mode.LANDED, Mode.IDLE):
            self.switching.reset()
            self.failsafe_reason = reason
            self.failsafe_action = action
            how = "PX4 AUTO.LAND" if action == "px4_land" else "descending in OFFBOARD on dead reckoning"
            self._set_mode(now_s, Mode.FAILSAFE, f"failsafe: {reason}; {how}")

    def link_lost(self, now_s: float, reason: str) -> None:
        """Stop commanding: nothing is sent until the operator resumes (the vehicle's own offboard
        failsafe takes over meanwhile)."""
        if self.mode not in (Mode.LINK_LOST, Mode.IDLE, Mode.LANDED):
            self.switching.reset()
            self.failsafe_reason = reason
            self._set_mode(now_s, Mode.LINK_LOST, f"link lost: {reason}; waiting for the operator")

    def resume(self, now_s: float, vehicle: VehicleStatus) -> bool:
        """The operator's explicit go-ahead after a link loss: on the ground it is over, in the air
        the vehicle is held where it is now (the runtime then re-enters OFFBOARD)."""
        if self.mode != Mode.LINK_LOST or self._est_t_s is None:
            return False
        if not vehicle.armed or vehicle.landed_state == LandedState.ON_GROUND:
            self._set_mode(now_s, Mode.LANDED, "resumed: the vehicle is on the ground")
            return True
        here = self.estimator.predicted(now_s).position_ned_m
        self.admittance.reset(here)
        self._hold = here.copy()
        self._braking = False
        self._set_mode(now_s, Mode.POSITION, "resumed by the operator: holding " + _fmt(here))
        return True

    def landed_by_vehicle(self, now_s: float) -> None:
        if self.mode != Mode.LANDED:
            self._set_mode(now_s, Mode.LANDED, "landed (vehicle)")

    # ---- the tick --------------------------------------------------------------------------
    def step(self, pose: Pose | None, now_s: float, vehicle: VehicleStatus) -> Command | None:
        """One tick; the command to send, or None while the link is lost (send nothing)."""
        if pose is not None:
            self._fuse(pose)
        elif self._est_t_s is not None and now_s - self._est_t_s > self.cfg.safety.mocap_coast_s:
            self._dead_reckon(now_s)
        dt = 0.0 if self._last_step_s is None else min(max(now_s - self._last_step_s, 0.0), 0.1)
        self._last_step_s = now_s
        if self._est_t_s is None:
            return self._send(Command.idle(now_s))
        # the commands sent since the last pose's capture are known: predict with the latest
        st = self._pred = self.estimator.predicted(
            now_s, self.thrust.accel_m_s2(self._last_cmd.thrust_norm),
            self._last_cmd.rates_frd_rad_s)
        if self.mode in (Mode.IDLE, Mode.LANDED):
            self._est = self.estimator.state()
            return self._send(Command.idle(now_s))
        if self.mode == Mode.LINK_LOST:
            self._est = self.estimator.state()
            return self._send(None)
        self._check_mocap(now_s)
        if self.mode == Mode.FAILSAFE:
            self._est = self.estimator.state()
            if vehicle.landed_state == LandedState.ON_GROUND and now_s - self._phase_t0 > 1.0:
                self._set_mode(now_s, Mode.LANDED, "touchdown (vehicle's land detector)")
                return self._send(Command.idle(now_s))
            return self._send(self._blind_descent(now_s, st.q_frd_to_ned))

        height = self._ground_z - float(st.position_ned_m[2])
        # near the floor its reaction is in f̂: not a push, never compensated; the force states
        # keep it (so velocity stays consistent) and are cleared once, as the vehicle lifts off
        near_ground = height < GROUND_CLEARANCE_M
        if self.mode == Mode.TAKEOFF and self._was_near_ground and not near_ground:
            self.estimator.reset_force()
            self._airborne_since = now_s
        self._was_near_ground = near_ground
        est = self._est = self.estimator.state()
        force = est.force_ned_n - self.force_offset_ned_n
        cancelled_n = est.force_ned_n  # what the position loop cancels: the offset too
        self._check_estimator(now_s, est)
        if self.mode == Mode.FAILSAFE:
            return self._send(self._blind_descent(now_s, st.q_frd_to_ned))

        self._advance_mission(now_s, dt, st, force, cancelled_n, vehicle)
        compensate = self.mode in (Mode.TAKEOFF, Mode.CALIBRATING, Mode.POSITION, Mode.INTERACTION, Mode.LANDING) \
            and not near_ground
        if compensate:
            torque_rate = self._torque_compensation.update(dt, self._torque_to_rate * est.torque_frd_nm)
            if self._yaw_admittance is not None:  # the twist is the hand's: turned with, not cancelled
                torque_rate[2] = 0.0
        else:
            torque_rate = None
            self._torque_compensation.reset()
        ref = self.admittance.reference(self._yaw, self._yaw_rate())
        if self._jerk_on:
            if compensate and self.mode in (Mode.POSITION, Mode.INTERACTION) and self.cfg.controller.force_compensation:
                ref = dataclasses.replace(ref, jerk_ned_m_s3=self._command_jerk.update(
                    dt, ref.accel_ned_m_s2, cancelled_n / self.cfg.vehicle.mass_kg, ref.jerk_ned_m_s3))
            else:
                self._command_jerk.reset()
        out = self.controller.update(
            ref, st.position_ned_m, st.velocity_ned_m_s,
            st.q_frd_to_ned, cancelled_n if compensate else np.zeros(3), self.cfg.vehicle.mass_kg, torque_rate)
        self._tilt = out.tilt_rad
        thrust = self.thrust.command(out.thrust_m_s2)
        thrust = min(max(thrust, self.cfg.controller.thrust_min), self.cfg.controller.thrust_max)
        if self.mode == Mode.LANDED:
            return self._send(Command.idle(now_s))
        return self._send(Command(now_s, thrust, out.rates_frd_rad_s))

    def _blind_descent(self, now_s: float, q: np.ndarray) -> Command:
        """Without a trustworthy pose: level the vehicle on the predicted attitude and sink slowly.
        The runtime also asks the autopilot to land, which overrides this when it is accepted."""
        level = frames.quat_exp(np.array([0.0, 0.0, self._yaw]))
        rates = attitude_rates(q, level, self.controller.rate_gain)
        return Command(now_s, self.thrust.command(FAILSAFE_THRUST_OF_G * frames.GRAVITY_M_S2), rates)

    def _advance_mission(self, now_s, dt, st, force, cancelled_n, vehicle: VehicleStatus) -> None:
        m = self.cfg.mission
        if self.mode == Mode.TAKEOFF:
            ref = self._ramp.at(now_s)
            self.admittance.track(ref)
            still_down = self._ground_z - float(st.position_ned_m[2]) < GROUND_CLEARANCE_M
            if still_down and self._ground_z - ref.position_ned_m[2] > LIFTOFF_REF_HEIGHT_M:
                # the reference has left and the vehicle has not: it needs more thrust than we think
                self.thrust.set_hover(min(self.hover_thrust + HOVER_SEARCH_PER_S * dt, self.cfg.controller.thrust_max))
            elif not still_down and self._airborne_since is not None and now_s - self._airborne_since > FORCE_SETTLE_S:
                c = self.cfg.controller
                explained = HoverTracker(self.thrust).update(dt, self._last_cmd.thrust_norm, float(force[2]),
                                                             self.mass_kg, (c.thrust_min, c.thrust_max))
                self.estimator.shift_force(np.array([0.0, 0.0, -explained]))
            goal = self._ramp.at(math.inf).position_ned_m
            if (self._ramp.done(now_s) and np.linalg.norm(st.position_ned_m - goal) < TAKEOFF_DONE_M
                    and np.linalg.norm(st.velocity_ned_m_s) < 0.2):
                self._hold = goal
                self._calib = []
                self._calibrated_at = None
                if m.identify:  # first the model (on the take-off's hover estimate), then the calibration on it
                    self._ident = flight_id.IdentificationMove(now_s, goal, self._yaw, m.identify_move_ned_m,
                                                               m.identify_yaw_rad)
                    self._ident_samples = flight_id.Samples()
                    self._set_mode(now_s, Mode.CALIBRATING,
                                   "identifying: drag, thrust curve and rate loop on a short move")
                else:
                    self._set_mode(now_s, Mode.CALIBRATING, "hover calibration")
        elif self.mode == Mode.CALIBRATING and self._ident is not None:
            ref = self._ident.at(now_s)
            self._yaw = ref.yaw_rad
            self.admittance.track(ref)
            cmd = self._last_cmd
            self._ident_samples.tick(now_s, st.velocity_ned_m_s, force, cmd.thrust_norm, cmd.rates_frd_rad_s)
            settle_s = flight_id.SETTLE_S + FIT_STAGGER_S * (self.cfg.vehicle.sysid % FIT_STAGGER_SLOTS)
            if now_s - self._ident.t0_s >= self._ident.duration_s + settle_s:
                self._finish_identification(now_s)
                self._calib = []
                self._phase_t0 = now_s
                self.events.append((now_s, "hover calibration"))
        elif self.mode == Mode.CALIBRATING:
            self.admittance.track(Reference(self._hold, np.zeros(3), np.zeros(3), self._yaw))
            if self._calibrated_at is None:
                self._calib.append((now_s, self._est.force_ned_n, self._last_cmd.thrust_norm))
                if now_s - self._phase_t0 >= m.calibration_s:
                    self._finish_calibration(now_s)
            elif now_s - self._calibrated_at < (IMU_SETTLE_S if self._imu_settle is not None else SETTLE_S):
                if self._imu_settle is not None and now_s - self._calibrated_at >= IMU_SKIP_S:
                    self._imu_settle.append(force)
            else:
                if self._imu_settle:
                    moved = np.mean(self._imu_settle, axis=0)
                    self.force_offset_ned_n = self.force_offset_ned_n + moved
                    self.events.append((now_s, f"with the accelerometer fused f̂ moved {_fmt(moved)} N: "
                                               "taken into the force offset"))
                self._imu_settle = None
                self.switching.reset()
                self._trajectory_t0 = now_s
                self._set_mode(now_s, Mode.POSITION, "position hold, admittance armed"
                               if self.admittance_enabled else "position hold, admittance off")
        elif self.mode in (Mode.POSITION, Mode.INTERACTION):
            fx, fy, fz = force.tolist()
            norm = math.sqrt(fx * fx + fy * fy + fz * fz)
            self._check_force(now_s, norm)
            listening = self.admittance_enabled and not self._paused and self._estimator_bad_since is None
            interacting = self.switching.update(now_s, norm) if listening else False
            if interacting and self.mode == Mode.POSITION:
                self._set_mode(now_s, Mode.INTERACTION, f"interaction: |f| = {norm:.2f} N")
            elif not interacting and self.mode == Mode.INTERACTION:
                self._springing_back = any(self.cfg.admittance.stiffness_n_per_m)
                self._braking = not self._springing_back
                self._set_mode(now_s, Mode.POSITION, f"position: |f| = {norm:.2f} N")
            self._speculate(now_s, listening and self.switching.counting_entry)
            desired = self._desired_now = self._desired(now_s)
            if self.mode == Mode.INTERACTION or self._speculating:
                cancelled = cancelled_n / self.cfg.vehicle.mass_kg if self.cfg.controller.force_compensation else None
                self.admittance.admit(dt, self.envelope.fade_push(self.admittance.position_ned_m, force), desired,
                                      cancelled)
            elif self._springing_back:  # K > 0: eq. (3) with nobody pushing brings it back onto Λd
                self.admittance.admit(dt, np.zeros(3), desired)
                if self._on_trajectory(desired):
                    self._springing_back = False
            elif self._braking:
                if self.admittance.brake(dt, desired):
                    self._braking = False
                    # K = 0: where the hand left it, the trajectory goes on from there
                    self._hold = self._hold + (self.admittance.position_ned_m - desired.position_ned_m)
                    self.events.append((now_s, "holding at " + _fmt(self.admittance.position_ned_m)))
            elif self._return is not None:
                self.admittance.track(_offset(desired, self._return.at(now_s)))
                if self._return.done(now_s):
                    self._return = None
            else:
                self.admittance.track(desired)
            self._keep_in_envelope(now_s, dt)
            self._turn_by_hand(now_s, dt)
            vx, vy, vz = self.admittance.velocity_ned_m_s.tolist()
            runaway = self._guard.check(now_s, self.mode == Mode.INTERACTION, math.sqrt(vx * vx + vy * vy + vz * vz),
                                        self._watch.outlier_fraction)
            if runaway is not None:
                self._pause(now_s, f"runaway guard: {runaway}")
        elif self.mode == Mode.LANDING:
            self.admittance.track(self._descent.at(now_s))
            fraction = self.thrust.accel_m_s2(self._last_cmd.thrust_norm) / frames.GRAVITY_M_S2
            landed_flag = vehicle.landed_state == LandedState.ON_GROUND
            up = -float(force[2]) / (self.mass_kg * frames.GRAVITY_M_S2)
            if self._touchdown.update(now_s, float(st.position_ned_m[2]), float(st.velocity_ned_m_s[2]),
                                      fraction, up) or (landed_flag and now_s - self._phase_t0 > 1.0):
                self._set_mode(now_s, Mode.LANDED, "touchdown")

    def _turn_by_hand(self, now_s: float, dt: float) -> None:
        """[yaw] admittance: the heading follows the estimated twist about the vertical."""
        yaw = self._yaw_admittance
        if yaw is None:
            return
        was = yaw.interacting
        listening = self.admittance_enabled and not self._paused and self._estimator_bad_since is None
        torque_z = float(self._est.torque_frd_nm[2]) if listening else 0.0
        self._yaw = yaw.update(now_s, dt, torque_z, self._yaw)
        if yaw.interacting != was:
            self.events.append((now_s, f"yaw interaction: τ_z = {torque_z:+.3f} N·m" if yaw.interacting
                                else f"yaw held at {math.degrees(self._yaw):+.1f}°"))

    def _speculate(self, now_s: float, counting: bool) -> None:
        """While the switching rule times a crossing, the reference already yields as eq. (3) says,
        so the vehicle gives way from the moment the push is seen and the switch itself changes
        nothing (the acceleration, and so the tilt, stay continuous). A crossing that ends before
        the dwell was noise, not a push: the reference returns to the hold point, so noise never
        makes it drift (the paper's reason for the rule)."""
        if counting and not self._speculating and self.mode == Mode.POSITION:
            self._speculating = True
            self._braking = False
            self._return = None
            self.admittance.begin_interaction()
        elif self._speculating and (self.mode == Mode.INTERACTION or not counting):
            self._speculating = False
            if self.mode == Mode.POSITION:  # timed out below the threshold, or the rule was reset
                self._return_to_hold(now_s)

    def _return_to_hold(self, now_s: float) -> None:
        """Take the reference's offset from Λd back to zero (a minimum-jerk move of the offset)."""
        a, d = self.admittance, self._desired(now_s)
        self._braking = False
        self._return = MinJerkMove(now_s, a.position_ned_m - d.position_ned_m, np.zeros(3), self._yaw,
                                   a.velocity_ned_m_s - d.velocity_ned_m_s, a.accel_ned_m_s2 - d.accel_ned_m_s2)

    def _yaw_rate(self) -> float:
        yaw = self._yaw_admittance
        return yaw.rate_rad_s if yaw is not None and self.mode in (Mode.POSITION, Mode.INTERACTION) else 0.0

    def _desired(self, now_s: float) -> Reference:
        """Λd now (world NED): the hold point, plus the desired trajectory once it has started."""
        if self._trajectory_t0 is None:
            return Reference(self._hold, np.zeros(3), np.zeros(3), self._yaw)
        r = self._trajectory.at(now_s - self._trajectory_t0)
        return Reference(self._hold + r.position_ned_m, r.velocity_ned_m_s, r.accel_ned_m_s2, self._yaw,
                         r.jerk_ned_m_s3)

    def _on_trajectory(self, desired: Reference) -> bool:
        a = self.admittance
        return (float(np.linalg.norm(a.position_ned_m - desired.position_ned_m)) < ON_TRAJECTORY_M
                and float(np.linalg.norm(a.velocity_ned_m_s - desired.velocity_ned_m_s)) < ON_TRAJECTORY_M_S)

    def _check_mocap(self, now_s: float) -> None:
        """Coast on the prediction through a short gap; beyond it, land. The gap must be seen on two
        ticks in a row, so one late tick after an event-loop stall is not a lost mocap."""
        gap = now_s - self._last_pose_t_s
        self._gap_ticks = self._gap_ticks + 1 if gap > self.cfg.safety.mocap_coast_s else 0
        if self._gap_ticks < 2 or self.mode == Mode.FAILSAFE:
            return
        self.enter_failsafe(now_s, f"no mocap pose for {gap:.2f} s", self.cfg.safety.mocap_loss_action)

    def _check_estimator(self, now_s: float, est) -> None:
        """Distrusted estimator: hold (no admittance); still bad after estimator_hold_s: land."""
        if self.mode not in (Mode.CALIBRATING, Mode.POSITION, Mode.INTERACTION):
            return
        bad = self._watch.update(now_s, bool(est.healthy), float(self._nis))
        if bad and self._estimator_bad_since is None:
            self._estimator_bad_since = now_s
            self.events.append((now_s, f"estimator unhealthy (NIS {self._nis:.0f}): holding"))
            self.hold(now_s, "estimator")
        elif bad and now_s - self._estimator_bad_since >= self.cfg.safety.estimator_hold_s:
            self.enter_failsafe(now_s, f"estimator unhealthy for {now_s - self._estimator_bad_since:.1f} s")
        elif not bad and self._estimator_bad_since is not None:
            self._estimator_bad_since = None
            self.events.append((now_s, "estimator healthy again"))

    def _check_force(self, now_s: float, norm_n: float) -> None:
        """An estimate beyond what a hand would apply is a collision or a fault, not a push; after
        any pause the rule listens again once |f̂| is back below the threshold."""
        if norm_n > self.cfg.safety.max_force_n and not self._paused:
            self._pause(now_s, f"|f| = {norm_n:.1f} N > {self.cfg.safety.max_force_n:g} N: treated as a collision")
        elif self._paused and norm_n < self.switching.cfg.threshold_n:
            self._paused = ""
            self.switching.reset()
            self.events.append((now_s, "force back below the threshold: admittance armed again"))

    def _pause(self, now_s: float, reason: str) -> None:
        """Leave interaction and hold; the switching rule stays deaf until |f̂| is below the threshold.
        A crossing still being timed was no push at all: its reference is put back on the hold point
        at once, as if it had never moved (it moved for a tenth of a second, a centimetre or two)."""
        self._paused = reason
        self.events.append((now_s, reason + ", holding"))
        if self._speculating:
            self.switching.reset()
            self._speculating = False
            self.admittance.reset(self._hold)
        self.hold(now_s, "guard")

    def _keep_in_envelope(self, now_s: float, dt_s: float) -> None:
        a = self.admittance
        a.position_ned_m, a.velocity_ned_m_s, a.accel_ned_m_s2, touched = self.envelope.limit(
            a.position_ned_m, a.velocity_ned_m_s, a.accel_ned_m_s2, self.mode == Mode.INTERACTION, dt_s)
        if self._guard.touched_wall(now_s, touched or self.envelope.at_wall(a.position_ned_m)):
            self.events.append((now_s, "reference at the geofence: " + _fmt(a.position_ned_m)))

    @property
    def _calibrating_hover(self) -> bool:
        return self.mode == Mode.CALIBRATING and self._ident is None and self._calibrated_at is None

    def _finish_calibration(self, now_s: float) -> None:
        times = np.array([t for t, _, _ in self._calib])
        forces = np.array([f for _, f, _ in self._calib])
        thrusts = np.array([u for _, _, u in self._calib])
        f_mean, u_mean = forces.mean(axis=0), float(thrusts.mean())
        # v̇z = g − c(u) + fz/m: a mean fz the vehicle does not feel is thrust the curve got wrong,
        # so at u_mean the vehicle truly makes c(u_mean) − fz/m; the curve is re-scaled through that
        old = self.hover_thrust
        truly = self.thrust.accel_m_s2(u_mean) - f_mean[2] / self.cfg.vehicle.mass_kg
        self.thrust.set_hover(self.thrust.hover_for(u_mean, truly))
        self.force_offset_ned_n = np.array([f_mean[0], f_mean[1], 0.0])
        self.estimator.shift_force(np.array([0.0, 0.0, -f_mean[2]]))
        self._calibrated_at = now_s
        self.events.append((now_s, f"calibrated: hover thrust {old:.3f} -> {self.hover_thrust:.3f}, "
                                   f"force offset {_fmt(self.force_offset_ned_n)} N"))
        steady = times >= times[0] + min(NOISE_SKIP_S, 0.5 * (times[-1] - times[0]))
        self.noise_floor = noise_floor.measure(times[steady], forces[steady], self.switching.cfg.dwell_s)
        if len(self._imu_residuals) > MIN_IMU_SAMPLES:
            # in hover, on the identified model and the poses alone, what the accelerometer says beyond
            # the model is its bias (a raw IMU's, or what EKF2 left of it) and its noise (vibration
            # mostly, which no datasheet gives): taken out, and weighed by what it is, from now on
            residuals = np.array(self._imu_residuals)
            self._imu_bias, sigma = residuals.mean(axis=0), residuals.std(axis=0)
            self.estimator.set_accel_noise(np.maximum(sigma, MIN_ACCEL_SIGMA_M_S2))
            self._imu_trusted = True
            self._imu_settle = []
            self.events.append((now_s, f"accelerometer measured in hover: bias {_fmt(self._imu_bias)}, noise "
                                       f"{_fmt(sigma)} m/s² (FRD); fused from now on"))
        self._imu_residuals = []
        self.events.append((now_s, self.noise_floor.summary()))
        verdict = self.noise_floor.verdict(self.switching.cfg.threshold_n)
        if verdict is not None and self.admittance_enabled:
            self.admittance_enabled = False
            self.admittance_note = verdict
            self.events.append((now_s, verdict))

    def _finish_identification(self, now_s: float) -> None:
        """Fit what the move showed and fly with it: the drag goes into the estimator's model (so
        f̂ is the external force only), a thrust gain off by more than its uncertainty re-shapes the
        thrust curve, each rate-loop time constant that fitted well replaces the configured one."""
        result = flight_id.fit(self._ident_samples, self.mass_kg, self.hover_thrust,
                               self.thrust.gain_m_s2(self.hover_thrust))
        self._ident = self._ident_samples = None
        self.identified = result
        self.events.append((now_s, result.summary()))
        self.estimator.set_drag(np.maximum(result.drag_ns_per_m, 0.0))
        gain = result.thrust_gain_m_s2
        if gain is not None and abs(gain - self.thrust.gain_m_s2(self.hover_thrust)) > 3 * result.thrust_gain_sigma_m_s2:
            self.thrust.set_motor_factor(flight_id.motor_factor_for(self.thrust, gain))
            self.events.append((now_s, f"thrust curve: {self.thrust.describe()} (identified)"))
        configured = self.cfg.vehicle.rate_time_constant_s
        rates = [T if T is not None and r is not None and r > RATE_FIT_MIN_R2 else configured[i]
                 for i, (T, r) in enumerate(zip(result.rate_time_constants_s, result.rate_fit_r2))]
        self.estimator.set_rate_time_constants(np.array(rates))
        self._torque_to_rate = np.array(rates) / np.asarray(self.cfg.vehicle.inertia_kg_m2)
        # roll and pitch answer through the same link and autopilot as the thrust (yaw's slow
        # loop fits a delay that is its own); the estimator then models the identified response
        fitted = [r is not None and r > RATE_FIT_MIN_R2 for r in result.rate_fit_r2[:2]]
        if result.command_delay_s is not None and all(fitted):
            self._history.delay_s = result.command_delay_s
            self.events.append((now_s, f"command delay {result.command_delay_s * 1e3:.0f} ms (roll and pitch's "
                                       "rate loop, identified): the estimator applies each command that much later"))

    def on_imu(self, sample: ImuSample) -> None:
        """An accelerometer sample (our clock, body FRD m/s²): fused in time order with the poses."""
        self.imu.push(sample)

    def _imu_due(self, t_s: float) -> list[ImuSample]:
        """The waiting accelerometer samples taken up to t_s, oldest first, back-to-back ones merged."""
        return merged(self.imu.due(t_s, self._est_t_s), IMU_MERGE_S)

    def _fuse_imu_until(self, t_s: float) -> None:
        """Predict to each waiting accelerometer sample taken before t_s and fuse it, oldest first."""
        self._fuse_imu_samples(self._imu_due(t_s))

    def _fuse_imu_samples(self, samples: list[ImuSample]) -> None:
        for sample in samples:
            u, w = self._history.mean(self._est_t_s, sample.t_s)
            self.estimator.predict(sample.t_s, self.thrust.accel_m_s2(u), w)
            self._est_t_s = sample.t_s
            self._fuse_imu_here(sample)

    def _fuse_imu_here(self, sample: ImuSample) -> None:
        """Fuse (or, before the hover calibration trusts it, measure) a sample at the filter time."""
        here = ImuSample(self._est_t_s, sample.specific_force_frd_m_s2)
        if self._imu_trusted:
            self.estimator.update_imu(ImuSample(here.t_s, here.specific_force_frd_m_s2 - self._imu_bias))
        elif self._calibrating_hover:
            self._imu_residuals.append(self.estimator.imu_residual(here))

    def _dead_reckon(self, now_s: float) -> None:
        """No poses: advance the filter on the commands alone, tick by tick (its covariance grows),
        so the controller flies on a prediction that is integrated finely rather than extrapolated."""
        self._fuse_imu_until(now_s)
        u, w = self._history.mean(self._est_t_s, now_s)
        self.estimator.predict(now_s, self.thrust.accel_m_s2(u), w)
        self._est_t_s = now_s

    def _fuse(self, pose: Pose) -> None:
        if self.gate.check(pose) is not None:
            return
        if self._est_t_s is not None and pose.t_s <= self._est_t_s:
            self.gate.rejected["late"] += 1  # the filter has already dead-reckoned past its capture time
            return
        if self._ident_samples is not None:
            self._ident_samples.pose(pose.t_s, pose.q_frd_to_ned)
        if self._est_t_s is None:
            self.estimator.initialize(pose, pose.t_s)
        else:
            # merged before they are split by time: a pair astride pose − IMU_AT_POSE_S is one sample
            samples = self._imu_due(pose.t_s)
            at_pose = [s for s in samples if s.t_s >= pose.t_s - IMU_AT_POSE_S]
            self._fuse_imu_samples(samples[:len(samples) - len(at_pose)])
            u, w = self._history.mean(self._est_t_s, pose.t_s)
            self.estimator.predict(pose.t_s, self.thrust.accel_m_s2(u), w)
            self._est_t_s = pose.t_s
            for sample in at_pose:
                self._fuse_imu_here(sample)
            _, self._nis = self.estimator.update(pose)
        self._est_t_s = pose.t_s
        self._last_pose_t_s = pose.t_s
        self.poses_fused += 1

    def _send(self, cmd: Command | None) -> Command | None:
        if self._sent is not None:
            cmd = self._sent(cmd)
        if cmd is not None:
            self._history.append(cmd.t_s, cmd.thrust_norm, cmd.rates_frd_rad_s)
            self._last_cmd = cmd
        return cmd

    def _set_mode(self, now_s: float, mode: Mode, text: str) -> None:
        self.mode = mode
        self._phase_t0 = now_s
        self.events.append((now_s, text))

    # ---- what the faces show ---------------------------------------------------------------
    def status(self, now_s: float) -> LoopStatus:
        """What the faces show, as of the last tick (nothing is recomputed here)."""
        if self._est is None and self._est_t_s is not None:  # fused a pose but not ticked yet
            self._pred, self._est = self.estimator.predicted(now_s), self.estimator.state()
        st, est = self._pred, self._est
        ready = est is not None
        d = self._desired_now if self.mode in (Mode.POSITION, Mode.INTERACTION) else None
        z3 = np.zeros(3)
        resting = self.mode in (Mode.IDLE, Mode.LANDED)  # f̂ is then the floor's reaction: not shown
        force = est.force_ned_n - self.force_offset_ned_n if ready and not resting else z3
        return LoopStatus(
            t_s=now_s, mode=self.mode, admittance_enabled=self.admittance_enabled,
            position_ned_m=st.position_ned_m if ready else z3,
            velocity_ned_m_s=st.velocity_ned_m_s if ready else z3,
            reference_ned_m=self.admittance.position_ned_m.copy(),
            reference_velocity_ned_m_s=self.admittance.velocity_ned_m_s.copy(),
            desired_ned_m=(d.position_ned_m if d else self.admittance.position_ned_m).copy(),
            desired_velocity_ned_m_s=(d.velocity_ned_m_s if d else self.admittance.velocity_ned_m_s).copy(),
            force_ned_n=force, force_norm_n=float(np.linalg.norm(force)),
            force_sigma_n=est.force_sigma_n if ready else z3,
            threshold_n=self.switching.cfg.threshold_n, dwell_s=self.switching.cfg.dwell_s,
            dwell_elapsed_s=self.switching.dwell_elapsed_s(now_s),
            thrust_norm=self._last_cmd.thrust_norm, rates_frd_rad_s=self._last_cmd.rates_frd_rad_s,
            hover_thrust=self.hover_thrust, estimator_healthy=bool(est.healthy) if ready else False,
            nis=float(self._nis), pose_age_s=now_s - self._last_pose_t_s,
            poses_fused=self.poses_fused, poses_rejected=sum(self.gate.rejected.values()),
            tilt_deg=math.degrees(self._tilt), failsafe_reason=self.failsafe_reason,
            noise_floor_n=self.noise_floor.dwell_floor_n if self.noise_floor else None,
            safe_threshold_n=self.noise_floor.safe_threshold_n if self.noise_floor else None,
            admittance_note=self.admittance_note,
        )

    def log_values(self, now_s: float) -> tuple:
        """The flight log's numbers of status(now_s), as Python floats in its column order
        (t_s, mode, x y z, vx vy vz, xr yr zr, vxr vyr vzr, xd yd zd, vxd vyd vzd, fx fy fz, |f|,
        thrust, p q r, hover_thrust, nis, pose_age_s): the same values without building a LoopStatus
        and its array copies, which the log would otherwise do on every tick. Λd is the reference
        wherever no desired trajectory was flown (take-off, calibration, landing)."""
        if self._est is None and self._est_t_s is not None:  # fused a pose but not ticked yet
            self._pred, self._est = self.estimator.predicted(now_s), self.estimator.state()
        st, est = self._pred, self._est
        a, cmd = self.admittance, self._last_cmd
        if est is None:
            pos = vel = force = (0.0, 0.0, 0.0)
            force_norm = 0.0
        else:
            pos, vel = st.position_ned_m.tolist(), st.velocity_ned_m_s.tolist()
            if self.mode in (Mode.IDLE, Mode.LANDED):  # f̂ is then the floor's reaction: not shown
                force, force_norm = (0.0, 0.0, 0.0), 0.0
            else:
                force = (est.force_ned_n - self.force_offset_ned_n).tolist()
                force_norm = math.sqrt(force[0] * force[0] + force[1] * force[1] + force[2] * force[2])
        rates = cmd.rates_frd_rad_s
        ref_p, ref_v = a.position_ned_m.tolist(), a.velocity_ned_m_s.tolist()
        d = self._desired_now if self.mode in (Mode.POSITION, Mode.INTERACTION) else None
        des_p, des_v = (ref_p, ref_v) if d is None else (d.position_ned_m.tolist(), d.velocity_ned_m_s.tolist())
        return (now_s, self.mode.value, *pos, *vel, *ref_p, *ref_v, *des_p, *des_v,
                *force, force_norm, cmd.thrust_norm,
                *(rates.tolist() if isinstance(rates, np.ndarray) else rates), self.hover_thrust,
                float(self._nis), now_s - self._last_pose_t_s)


def _offset(desired: Reference, offset: Reference) -> Reference:
    """Λd plus an offset move (position, velocity, acceleration, jerk all added)."""
    jerk = offset.jerk_ned_m_s3 if desired.jerk_ned_m_s3 is None else desired.jerk_ned_m_s3 + offset.jerk_ned_m_s3
    return Reference(desired.position_ned_m + offset.position_ned_m, desired.velocity_ned_m_s + offset.velocity_ned_m_s,
                     desired.accel_ned_m_s2 + offset.accel_ned_m_s2, desired.yaw_rad, jerk)


def _fmt(v: np.ndarray) -> str:
    return "(" + ", ".join(f"{x:+.2f}" for x in v) + ")"
