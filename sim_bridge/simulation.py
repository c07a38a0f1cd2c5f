"""The whole simulated vehicle without I/O: airframe + firmware + autopilot + scenario + hand + mocap.

Pure and clock-injected: `t_s` is simulation time in seconds since start, advanced in the rigid
body's fixed steps. Two ways to fly the same airframe, scenario, mocap and truth log:

- `Simulation`: the standalone vehicle. The autopilot (sim_bridge.autopilot: commander, OFFBOARD,
  AUTO.LAND/LOITER, land detector) runs every `1 / AUTOPILOT_RATE_HZ` and hands its thrust + body
  rate setpoint to the onboard flight controller (sim_bridge.flight_controller: PX4's rate loop,
  allocation and thrust model at IMU_GYRO_RATEMAX), which drives the ESCs.
- `HilSimulation`: the motors come from outside, for PX4 SITL flying this physics. Interface:
  `set_actuator_controls(controls, armed)` with PX4's HIL_ACTUATOR_CONTROLS: `controls[0:4]` the
  motor outputs 0..1 in PX4's motor order (the airframe's rotor order; `iris` is airframe 10016's),
  `armed` = its `mode` has MAV_MODE_FLAG_SAFETY_ARMED (disarmed: the ESCs stop the motors); they
  hold until the next call. `read_imu(dt_s)` samples the IMU (gyro rad/s and accelerometer m/s^2,
  body FRD, the truth's mean since the last reading, with the airframe's bias, noise and
  vibration), `read_mag(dt_s)` the magnetometer
  (gauss, FRD) and `read_baro(dt_s)` the barometer (hPa, m AMSL, degC) for HIL_SENSOR; the rigid body's truth
  (`quad`: position, velocity, attitude, rates) is there for HIL_GPS / HIL_STATE_QUATERNION. Set
  `custom_mode` and `landed_state` from PX4's HEARTBEAT / EXTENDED_SYS_STATE for the truth log;
  the scenario's "takeoff" time reference follows `armed`. No autopilot model runs: PX4 is it.

`vehicle.py` drives `Simulation` in real time; a lockstep harness can drive either directly. The
ground-truth sink gets a row every 10 ms, the mocap sink a frame at the mocap rate. Frames: world
NED, body FRD.

The step runs at the physics rate for every simulated vehicle: `advance_to` runs the stretches
between the events Python has to see (an autopilot tick, a truth row, a mocap frame, a touchdown)
in one compiled call each (sim_bridge.kernel.run), the scenario's pushes included; the autopilot
gets a lazy view of the state (numpy arrays only if its AUTO controller reads them) and the flight
controller a new setpoint only when the autopilot's changed.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from sim_bridge import kernel
from sim_bridge.autopilot import AUTOPILOT_RATE_HZ, Autopilot
from sim_bridge.dynamics import Quadrotor, quat_wxyz_from_matrix
from sim_bridge.flight_controller import FIRMWARE_PARAMS, Multicopter
from sim_bridge.mocap import MocapFrame, MocapModel
from sim_bridge.params import SimConfig
from sim_bridge.scenario import Scenario, ScenarioClock
from sim_bridge.sensors import Barometer, Imu, Magnetometer, NormalStream

TRUTH_PERIOD_S = 0.01
# PX4 integrates the IMU over 1 / IMU_INTEG_RATE (200 Hz) before publishing it (HIGHRES_IMU).
IMU_INTEGRATION_S = 1.0 / 200.0
# Columns of a truth row as the simulation makes it; the CSV log puts t_mono_s in front.
TRUTH_COLUMNS = (
    "t_sim_s",
    "x_m", "y_m", "z_m",
    "vx_m_s", "vy_m_s", "vz_m_s",
    "ax_m_s2", "ay_m_s2", "az_m_s2",
    "qw", "qx", "qy", "qz",
    "p_rad_s", "q_rad_s", "r_rad_s",
    "fx_n", "fy_n", "fz_n",
    "tx_nm", "ty_nm", "tz_nm",
    "drag_fx_n", "drag_fy_n", "drag_fz_n",
    "esc0", "esc1", "esc2", "esc3",
    "rotor0_rad_s", "rotor1_rad_s", "rotor2_rad_s", "rotor3_rad_s",
    "thrust_norm_cmd", "armed", "custom_mode", "landed_state",
)  # fmt: skip
_MOTORS_OFF = (0.0, 0.0, 0.0, 0.0)
_NO_ARRAY = np.zeros(0)  # kernel.run without a flight controller (HIL)
_NO_INDEX = np.zeros(1, dtype=np.int64)

TruthSink = Callable[[tuple[float, ...]], None]
MocapSink = Callable[[MocapFrame], None]


class _StateView:
    """The autopilot's estimate (EstimatedState's fields) read from the rigid body when asked."""

    __slots__ = ("_quad",)

    def __init__(self, quad: Quadrotor) -> None:
        self._quad = quad

    @property
    def position_ned_m(self) -> np.ndarray:
        return self._quad.position_ned_m

    @property
    def velocity_ned_m_s(self) -> np.ndarray:
        return self._quad.velocity_ned_m_s

    @property
    def r_frd_to_ned(self) -> np.ndarray:
        return self._quad.r_frd_to_ned

    @property
    def on_ground(self) -> bool:
        return bool(self._quad._q[kernel.ON_GROUND])

    @property
    def accel_down_m_s2(self) -> float:
        return float(self._quad._q[kernel.A + 2])

    @property
    def thrust_axis_down(self) -> float:
        return float(self._quad._q[kernel.R + 8])


class _World:
    """What both ways of flying share: the rigid body and IMU, the scenario and hand, mocap, truth.

    `spawn_ned_m`: where the vehicle starts (on the floor: z is clamped to 0 by the floor).
    `scenario_delay_s`: the scenario runs this much later than its time reference (a fleet's stagger).
    """

    def __init__(
        self,
        config: SimConfig,
        quad: Quadrotor,
        imu: Imu,
        scenario: Scenario | None,
        truth_sink: TruthSink | None,
        mocap_sink: MocapSink | None,
        spawn_ned_m: Sequence[float],
        scenario_delay_s: float,
    ) -> None:
        self.config = config
        self.quad = quad
        self.imu = imu
        self.spawn_ned_m = (float(spawn_ned_m[0]), float(spawn_ned_m[1]), float(spawn_ned_m[2]))
        self.mocap = MocapModel(config.mocap)
        self.scenario = scenario
        self.scenario_clock = ScenarioClock(scenario.time_reference if scenario else "takeoff")
        self.scenario_delay_s = float(scenario_delay_s)
        self.truth_sink = truth_sink
        self.mocap_sink = mocap_sink
        # the hand, the scenario's force and torque of the last step, its time origin, for the kernel
        self._w = w = np.zeros(kernel.WORLD_SIZE)
        # (start, end, ramp, fx, fy, fz, tx, ty, tz) of each push, for Scenario.force_at's arithmetic
        pushes = [(p.start_s, p.end_s, p.ramp_s, *p.force_n, *p.torque_nm) for p in scenario.pushes] if scenario else []
        self._pushes = np.array(pushes, dtype=float).reshape(len(pushes), 9)
        w[kernel.W_PUSHES_FROM] = min((p[0] for p in pushes), default=0.0)  # no push outside this window
        w[kernel.W_PUSHES_TO] = max((p[1] for p in pushes), default=0.0)
        w[kernel.W_DELAY] = self.scenario_delay_s
        self._next_truth_s = TRUTH_PERIOD_S

    @property
    def t_s(self) -> float:
        return self.quad.t_s

    @property
    def scenario_t_s(self) -> float | None:
        """Scenario time of the current step (None before its time reference, e.g. take-off)."""
        origin_s = self.scenario_clock.origin_s
        if origin_s is None:
            return None
        t_s = self.quad.t_s - origin_s
        return t_s - self.scenario_delay_s if self.scenario_delay_s else t_s

    @property
    def manual_force_ned_n(self) -> np.ndarray:
        """The hand's force (world NED, N), added to the scenario's."""
        return self._w[kernel.W_MANUAL:kernel.W_MANUAL + 3].copy()

    @property
    def force_ext_ned_n(self) -> np.ndarray:
        """Scenario + manual external force (world NED, N) of the last step."""
        return self._w[kernel.W_FORCE:kernel.W_FORCE + 3].copy()

    @property
    def torque_ext_frd_nm(self) -> np.ndarray:
        """Scenario external torque (body FRD, N m) of the last step."""
        return self._w[kernel.W_TORQUE:kernel.W_TORQUE + 3].copy()

    def set_manual_force(self, force_ned_n: Sequence[float]) -> None:
        """A hand on the vehicle (world NED, N), added to the scenario's force until changed."""
        fx, fy, fz = (float(v) for v in force_ned_n)
        self._w[kernel.W_MANUAL:kernel.W_MANUAL + 3] = (fx, fy, fz)

    def advance_to(self, t_s: float) -> int:
        """Run fixed steps until simulation time reaches t_s (to within half a step); return the count."""
        n = int((t_s - self.quad.t_s) / self.quad.dt_s + 0.5)
        left = n
        while left > 0:
            left -= self._stretch(left)
        return max(n, 0)

    def step(self) -> None:
        """One fixed step."""
        self._stretch(1)

    def _stretch(self, n: int) -> int:
        """Up to n steps, to the next event; how many were made."""
        raise NotImplementedError

    def _run(self, n: int, armed: bool, every: int, m, fc, fs, ic, normals) -> int:
        """kernel.run with the world's side of it: the scenario clock, the sinks' next instants and
        what is due after the stretch's last step."""
        w, clock = self._w, self.scenario_clock
        origin_s = clock.origin_s
        w[kernel.W_ARMED] = 1.0 if armed else 0.0
        w[kernel.W_ORIGIN] = math.nan if origin_s is None else origin_s
        w[kernel.W_NEXT_TRUTH] = self._next_truth_s if self.truth_sink is not None else math.inf
        w[kernel.W_NEXT_MOCAP] = self.mocap._next_capture_s if self.mocap_sink is not None else math.inf
        quad = self.quad
        if normals is None:
            done = kernel.run(n, every, quad._q, quad._qc, _NO_ARRAY, _NO_ARRAY, _NO_ARRAY, _NO_ARRAY, _NO_ARRAY, _NO_INDEX, w, self._pushes)
        else:
            normals.refill()
            done = kernel.run(n, every, quad._q, quad._qc, m, fc, fs, ic, normals.block, normals.at, w, self._pushes)
        if origin_s is None and not math.isnan(w[kernel.W_ORIGIN]):
            clock.origin_s = float(w[kernel.W_ORIGIN])
        if quad._q[kernel.EVENTS]:
            quad.finish_step()
            if normals is None:
                kernel.accumulate_imu(quad._q)
        self._after_step()
        return done

    def _after_step(self) -> None:
        """The truth row and the mocap frame due after a step."""
        quad = self.quad
        t_s = quad.t_s
        if self.truth_sink is not None and t_s + 1e-9 >= self._next_truth_s:
            self._next_truth_s += TRUTH_PERIOD_S
            self.truth_sink(self.truth_row())
        mocap = self.mocap
        if t_s + 1e-9 >= mocap._next_capture_s and self.mocap_sink is not None:  # mocap.due(t_s)
            q = quad._q
            self.mocap_sink(mocap.capture_floats(t_s, q[kernel.P:kernel.P + 3].tolist(), q[kernel.R:kernel.R + 9].tolist()))

    def _status(self) -> tuple[float, int, int, int]:
        """(thrust_norm_cmd, armed, custom_mode, landed_state) for the truth row."""
        raise NotImplementedError

    def read_accel(self, dt_s: float) -> tuple[float, float, float]:
        """The accelerometer now (specific force, body FRD, m/s^2), averaged over dt_s."""
        quad = self.quad
        return self.imu.read_accel(quad.specific_force_floats(), quad.rotor_angle_rad, quad.mean_rotor_speed_rad_s, dt_s)

    def truth_row(self) -> tuple[float, ...]:
        """The current ground truth, in the order of TRUTH_COLUMNS."""
        q, w = self.quad._q.tolist(), self._w.tolist()
        qw, qx, qy, qz = quat_wxyz_from_matrix(q[kernel.R:kernel.R + 9])
        return (
            q[kernel.T],
            *q[kernel.P:kernel.A + 3],  # position, velocity, acceleration
            qw, qx, qy, qz,
            *q[kernel.W:kernel.W + 3],
            *w[kernel.W_FORCE:kernel.W_TORQUE + 3],  # force, torque
            *q[kernel.F_DRAG:kernel.F_DRAG + 3],
            *(q[kernel.SIGNALS:kernel.SIGNALS + 4] if q[kernel.MOTORS_ON] else _MOTORS_OFF),
            *q[kernel.ROTOR:kernel.ROTOR + 4],
            *self._status(),
        )  # fmt: skip


class Simulation(_World):
    """The standalone vehicle: advance with `advance_to(t_s)` or `step()`; feed it setpoints,
    commands and parameters in between."""

    def __init__(
        self,
        config: SimConfig,
        scenario: Scenario | None = None,
        truth_sink: TruthSink | None = None,
        mocap_sink: MocapSink | None = None,
        *,
        spawn_ned_m: Sequence[float] = (0.0, 0.0, 0.0),
        scenario_delay_s: float = 0.0,
    ) -> None:
        self.autopilot = Autopilot(config.px4, config.autopilot)
        self.vehicle = Multicopter(config, self.autopilot.px4, position_ned_m=spawn_ned_m)
        vehicle = self.vehicle
        super().__init__(config, vehicle.quad, vehicle.imu, scenario, truth_sink, mocap_sink, spawn_ned_m, scenario_delay_s)
        self._autopilot_every_steps = max(1, round(config.vehicle.physics_rate_hz / AUTOPILOT_RATE_HZ))
        self._state = _StateView(self.quad)
        self._last_cmd = None

    def on_setpoint(self, thrust_norm: float | None, rate_cmd_frd_rad_s: Sequence[float]) -> None:
        self.autopilot.on_setpoint(self.t_s, thrust_norm, rate_cmd_frd_rad_s)

    def command(self, command_id: int, params: Sequence[float]) -> int | None:
        return self.autopilot.command(self.t_s, command_id, params)

    def set_param(self, name: str, value: float | int) -> None:
        """Set an already validated PX4 parameter; the firmware takes it at once (as PX4's modules do
        on a parameter update). SimConfigError, and nothing changed, if the firmware cannot fly with it."""
        if name in FIRMWARE_PARAMS:
            self.vehicle.configure({**self.autopilot.px4, name: value})
        self.autopilot.set_param(name, value)

    def imu_sample(self) -> tuple[int, tuple[float, float, float], tuple[float, float, float]]:
        """(time_usec on the boot clock, accelerometer m/s^2, gyro rad/s), body FRD, for HIGHRES_IMU:
        the gyro sample the rate loop read last, the accelerometer averaged as PX4's IMU integration is."""
        return int(self.quad.t_s * 1e6), self.read_accel(IMU_INTEGRATION_S), self.vehicle.gyro_frd_rad_s

    def _stretch(self, n: int) -> int:
        q = self.quad._q
        every = self._autopilot_every_steps
        autopilot, vehicle = self.autopilot, self.vehicle
        if int(q[kernel.STEPS]) % every == 0:
            cmd = autopilot.update(float(q[kernel.T]), self._state)
            if cmd is not self._last_cmd:  # commands are immutable: the same one needs no update
                self._last_cmd = cmd
                vehicle.set_setpoint(cmd.thrust_norm, cmd.rate_cmd_frd_rad_s)
            vehicle._m[kernel.MC_LANDED] = 1.0 if autopilot.maybe_landed else 0.0
        fc = vehicle.controller
        return self._run(n, autopilot.armed, every, vehicle._m, fc._c, fc._x, vehicle.imu.gyro_constants, vehicle.imu.gyro.normals)

    def _status(self) -> tuple[float, int, int, int]:
        autopilot = self.autopilot
        return self.vehicle.thrust_norm, int(autopilot.armed), autopilot.custom_mode, autopilot.landed_state


class HilSimulation(_World):
    """The airframe with its motors commanded from outside (PX4's HIL_ACTUATOR_CONTROLS); see the
    module docstring for the interface."""

    def __init__(
        self,
        config: SimConfig,
        scenario: Scenario | None = None,
        truth_sink: TruthSink | None = None,
        mocap_sink: MocapSink | None = None,
        *,
        spawn_ned_m: Sequence[float] = (0.0, 0.0, 0.0),
        scenario_delay_s: float = 0.0,
    ) -> None:
        quad = Quadrotor(config.vehicle, position_ned_m=spawn_ned_m)
        imu = Imu(config.imu, config.vehicle.rotor_max_speed_rad_s)
        super().__init__(config, quad, imu, scenario, truth_sink, mocap_sink, spawn_ned_m, scenario_delay_s)
        # their own noise streams (keys 2, 3 after the IMU's gyro and accelerometer)
        self.mag = Magnetometer(config.mag, NormalStream(config.imu.seed, 2))
        self.baro = Barometer(config.baro, NormalStream(config.imu.seed, 3))
        self.armed = False
        self.custom_mode = 0  # PX4's, for the truth log (HEARTBEAT.custom_mode)
        self.landed_state = 0  # PX4's MAV_LANDED_STATE, for the truth log

    def set_actuator_controls(self, controls: Sequence[float], armed: bool) -> None:
        """PX4's motor outputs (HIL_ACTUATOR_CONTROLS.controls, 0..1, its motor order; the first 4
        are used) and whether it is armed; held until the next call."""
        self.armed = bool(armed)
        self.quad.set_motor_commands([float(u) for u in controls[:4]] if self.armed else None)

    def read_imu(self, dt_s: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(gyro rad/s, accelerometer m/s^2), body FRD, of the interval since the last reading (dt_s,
        the HIL_SENSOR period): the mean of the true rate and specific force over its steps, as an
        IMU integrates them (an impulse such as a touchdown is not lost between two samples), with
        the noise of that interval; the instantaneous truth if no step was made since."""
        quad = self.quad
        q = quad._q
        n = int(q[kernel.IMU_STEPS])  # the body rate and specific force summed over that many steps (FRD)
        if n:
            s = q[kernel.IMU_SUM:kernel.IMU_SUM + 6].tolist()
            rate = (s[0] / n, s[1] / n, s[2] / n)
            force = (s[3] / n, s[4] / n, s[5] / n)
            q[kernel.IMU_SUM:kernel.IMU_STEPS + 1] = 0.0
        else:
            rate, force = quad._w, quad.specific_force_floats()
        angle, speed = quad.rotor_angle_rad, quad.mean_rotor_speed_rad_s
        return self.imu.read_gyro(rate, angle, speed, dt_s), self.imu.read_accel(force, angle, speed, dt_s)

    def read_mag(self, dt_s: float) -> tuple[float, float, float]:
        """The magnetometer (body FRD, gauss), averaged over dt_s."""
        return self.mag.read(self.quad._r, dt_s)

    def read_baro(self, dt_s: float) -> tuple[float, float, float]:
        """The barometer: (abs_pressure hPa, pressure_alt m AMSL, temperature degC), averaged over dt_s."""
        return self.baro.read(-self.quad._p[2], dt_s)

    def _stretch(self, n: int) -> int:
        return self._run(n, self.armed, 0, None, None, None, None, None)

    def _status(self) -> tuple[float, int, int, int]:
        return math.nan, int(self.armed), self.custom_mode, self.landed_state
