"""Fly the ground station's ControlLoop against sim_bridge's physics on one injected clock.

No sockets and faster than real time: this is how the tests measure long flights (60 s hover,
felt mass and damping) in seconds. The MAVLink path itself is exercised by the end-to-end tests
with separate processes; here the autopilot is taken as armed in OFFBOARD once take-off starts, and
each setpoint goes to the airframe's onboard flight controller (PX4's rate loop, allocation and
thrust model on the IMU's gyro: sim_bridge.flight_controller.Multicopter) as on the real vehicle.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from groundstation.config import Config
from groundstation.estimation import ImuSample
from groundstation.loop import ControlLoop
from groundstation.replay.inputlog import InputLogWriter
from groundstation.replay.recorder import RecordingLoop
from groundstation.report import evaluate_columns
from groundstation.types import LandedState, Mode, Pose, VehicleStatus
from sim_bridge.flight_controller import Multicopter
from sim_bridge.mocap import MocapModel
from sim_bridge.params import SimConfig
from sim_bridge.scenario import Scenario, ScenarioClock
from sim_bridge.simulation import IMU_INTEGRATION_S


@dataclass
class Trace:
    t_s: list = field(default_factory=list)
    mode: list = field(default_factory=list)
    p_true: list = field(default_factory=list)
    v_true: list = field(default_factory=list)
    a_true: list = field(default_factory=list)
    f_true: list = field(default_factory=list)
    f_hat: list = field(default_factory=list)
    ref: list = field(default_factory=list)
    ref_v: list = field(default_factory=list)
    des: list = field(default_factory=list)
    des_v: list = field(default_factory=list)
    thrust: list = field(default_factory=list)
    rates: list = field(default_factory=list)
    hover_thrust: list = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.array(v) for k, v in dataclasses.asdict(self).items()}

    def report_columns(self) -> tuple[dict, dict]:
        """(flight-log columns, truth columns) as groundstation.report.evaluate_columns wants them."""
        a = self.arrays()
        log = {"t_s": a["t_s"], "mode": a["mode"], "hover_thrust": a["hover_thrust"]}
        for i, c in enumerate(("p_rad_s", "q_rad_s", "r_rad_s")):
            log[c] = a["rates"][:, i]
        truth = {"t_mono_s": a["t_s"], "armed": (a["mode"] != "landed") & (a["mode"] != "idle")}
        for i, ax in enumerate("xyz"):
            log[f"f{ax}_n"] = a["f_hat"][:, i]
            log[f"{ax}r_m"] = a["ref"][:, i]
            log[f"v{ax}r_m_s"] = a["ref_v"][:, i]
            log[f"{ax}d_m"] = a["des"][:, i]
            log[f"v{ax}d_m_s"] = a["des_v"][:, i]
            truth[f"{ax}_m"] = a["p_true"][:, i]
            truth[f"v{ax}_m_s"] = a["v_true"][:, i]
            truth[f"a{ax}_m_s2"] = a["a_true"][:, i]
            truth[f"f{ax}_n"] = a["f_true"][:, i]
        return log, truth


WATCHDOG_S = 0.015
IMU_LATENCY_S = 0.003  # HIGHRES_IMU (at [link] imu_hz) over a link a little faster than the mocap


class Lockstep:
    def __init__(self, cfg: Config, sim: SimConfig, scenario: Scenario | None = None, inputs: Path | None = None):
        """`inputs`: record the loop's inputs there, as the runtime does (close() writes the rest)."""
        self.cfg = cfg
        if cfg.yaw.admittance:  # as the runtime does at connect (Runtime._free_yaw)
            sim = dataclasses.replace(sim, px4=dataclasses.replace(sim.px4, MC_YAWRATE_I=0.0))
        self.vehicle_model = Multicopter(sim)
        self.quad = self.vehicle_model.quad
        self.landed_thrust_norm = sim.autopilot.landed_thrust_norm
        self.mocap = MocapModel(sim.mocap)
        self.latency_s = sim.mocap.latency_s
        self.inputs = InputLogWriter(inputs) if inputs is not None else None
        self.loop = RecordingLoop(cfg, self.inputs) if self.inputs is not None else ControlLoop(cfg)
        self.loop.set_hover_thrust(0.0, sim.px4.MPC_THR_HOVER, "MPC_THR_HOVER")
        self.loop.set_thrust_model(0.0, sim.px4.THR_MDL_FAC, "THR_MDL_FAC")  # as the runtime reads them at connect
        self.scenario = scenario
        self.clock = ScenarioClock(scenario.time_reference if scenario else "start")
        self.vehicle = VehicleStatus(connected=True, armed=True, flight_mode="OFFBOARD",
                                     landed_state=LandedState.ON_GROUND)
        self.t_s = 0.0
        self._pending: list[tuple[float, Pose]] = []
        self.trace = Trace()
        self.manual_force_ned_n = np.zeros(3)
        self.mocap_on = True  # a test switches the mocap off to fly a mocap loss
        self._last_tick_s = 0.0
        self._imu_period_s = 1.0 / cfg.link.imu_hz
        self._next_imu_s = self._imu_period_s
        self._imu_pending: list[ImuSample] = []

    def run_until(self, t_end_s: float, stop=None) -> None:
        """Advance to t_end (or until stop(self) is true), ticking the loop on every mocap frame."""
        while self.t_s < t_end_s - 1e-12:
            self.vehicle_model.step()
            self.t_s = self.quad.t_s
            scen_t = self.clock.update(self.t_s, True, -self.quad.position_ned_m[2])
            force, torque = self.scenario.force_at(scen_t) if self.scenario else (np.zeros(3), np.zeros(3))
            self.quad.set_external(force + self.manual_force_ned_n, torque)
            if self.mocap.due(self.t_s):
                frame = self.mocap.capture(self.t_s, self.quad.position_ned_m, self.quad.r_frd_to_ned)
                pose = Pose(frame.capture_t_s, np.array(frame.position_ned_m), np.array(frame.quat_wxyz), "quad1")
                self._pending.append((frame.send_t_s, pose))
            if self.t_s + 1e-9 >= self._next_imu_s:  # HIGHRES_IMU, as the link would hand it over
                self._next_imu_s += self._imu_period_s
                q = self.quad
                accel = self.vehicle_model.imu.read_accel(q.specific_force_floats(), q.rotor_angle_rad,
                                                          q.mean_rotor_speed_rad_s, IMU_INTEGRATION_S)
                self._imu_pending.append(ImuSample(self.t_s, np.array(accel)))
            while self._imu_pending and self._imu_pending[0].t_s + IMU_LATENCY_S <= self.t_s + 1e-9:
                self.loop.on_imu(self._imu_pending.pop(0))
            while self._pending and self._pending[0][0] <= self.t_s + 1e-9:
                _, pose = self._pending.pop(0)
                if self.mocap_on:
                    self._tick(pose, force + self.manual_force_ned_n)
            if self.t_s - self._last_tick_s >= WATCHDOG_S:  # as the runtime's watchdog does
                self._tick(None, force + self.manual_force_ned_n)
            if stop is not None and stop(self):
                return

    def _tick(self, pose: Pose | None, force_true: np.ndarray) -> None:
        self._last_tick_s = self.t_s
        self.vehicle.landed_state = LandedState.ON_GROUND if self.quad.on_ground else LandedState.IN_AIR
        cmd = self.loop.step(pose, self.t_s, self.vehicle)
        assert cmd is not None, "the lockstep harness never loses the link"
        armed = self.loop.mode not in (Mode.IDLE, Mode.LANDED)
        # PX4 freezes the rate integrator while its land detector says (maybe) landed: on the floor
        # without thrust (sim_bridge.autopilot's rule, without its hysteresis).
        landed = self.quad.on_ground and cmd.thrust_norm <= self.landed_thrust_norm
        self.vehicle_model.set_setpoint(cmd.thrust_norm, cmd.rates_frd_rad_s if armed else None, landed)
        s = self.loop.status(self.t_s)
        tr = self.trace
        tr.t_s.append(self.t_s)
        tr.mode.append(s.mode.value)
        tr.p_true.append(self.quad.position_ned_m.copy())
        tr.v_true.append(self.quad.velocity_ned_m_s.copy())
        tr.a_true.append(self.quad.accel_ned_m_s2.copy())
        tr.f_true.append(force_true.copy())
        tr.f_hat.append(s.force_ned_n)
        tr.ref.append(s.reference_ned_m)
        tr.ref_v.append(s.reference_velocity_ned_m_s)
        tr.des.append(s.desired_ned_m)
        tr.des_v.append(s.desired_velocity_ned_m_s)
        tr.thrust.append(cmd.thrust_norm)
        tr.rates.append(np.array(cmd.rates_frd_rad_s, float))
        tr.hover_thrust.append(s.hover_thrust)

    def close(self) -> None:
        if self.inputs is not None:
            self.inputs.close()

    def report(self) -> dict:
        return evaluate_columns(*self.trace.report_columns(), self.cfg)

    def land(self, timeout_s: float = 20.0) -> None:
        assert self.loop.land(self.t_s)
        self.run_until(self.t_s + timeout_s, stop=lambda s: s.loop.mode == Mode.LANDED)

    def take_off_and_settle(self, timeout_s: float = 20.0) -> float:
        """Start on the ground, take off, calibrate; returns the time POSITION mode was reached."""
        self.run_until(self.t_s + 0.5)
        assert self.loop.takeoff(self.t_s)
        self.run_until(self.t_s + timeout_s, stop=lambda s: s.loop.mode == Mode.POSITION)
        assert self.loop.mode == Mode.POSITION, f"stuck in {self.loop.mode}"
        return self.t_s
