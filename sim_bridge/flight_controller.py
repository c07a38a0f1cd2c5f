"""The vehicle's firmware between a body-rate setpoint and its ESCs, and the airframe it flies.

`FlightController` is what PX4 runs between a SET_ATTITUDE_TARGET (body rates FRD rad/s +
normalized collective thrust 0..1) and the motor outputs, at the gyro rate IMU_GYRO_RATEMAX:

    raw gyro --AngularVelocityFilter--> rate, d(rate)/dt --RateController--> torque setpoint (-1..1)
    torque, thrust --ControlAllocator--> rotor thrust 0..1 --THR_MDL_FAC inverse--> ESC signal 0..1

all configured from PX4 parameters (sim_bridge.params.Px4Params names). The rotor geometry, KM and
thrust model are what the firmware *believes* (`[px4]` of the airframe), not the airframe's truth.

`Multicopter` is an airframe (sim_bridge.dynamics.Quadrotor) with its IMU (sim_bridge.sensors) and
this firmware: `set_setpoint(thrust, rates)`, then `step()` at the physics rate runs the rate loop
on the steps where a gyro sample is due (k / IMU_GYRO_RATEMAX s, the first step at or after each:
400 Hz on 1 kHz physics is 2 and 3 ms apart). Frames: world NED, body FRD. No I/O, no clock.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence

from sim_bridge.allocation import ControlAllocator, thrust_model_signal
from sim_bridge.dynamics import Quadrotor, hover_signal
from sim_bridge.params import SimConfig, SimConfigError
from sim_bridge.rate_control import AngularVelocityFilter, RateController
from sim_bridge.sensors import Imu

# The parameters the firmware below reads: setting one rebuilds it (PX4's parameters_updated()).
FIRMWARE_PARAMS = frozenset(
    {"THR_MDL_FAC", "MC_YAW_TQ_CUTOFF", "IMU_GYRO_CUTOFF", "IMU_DGYRO_CUTOFF", "IMU_GYRO_RATEMAX"}
    | {f"CA_ROTOR{i}_{k}" for i in range(4) for k in ("PX", "PY", "KM")}
    | {f"MC_{a}RATE_{k}" for a in ("ROLL", "PITCH", "YAW") for k in ("P", "I", "D", "FF", "K")}
    | {"MC_RR_INT_LIM", "MC_PR_INT_LIM", "MC_YR_INT_LIM"}
)


def true_hover_thrust_norm(config: SimConfig) -> float:
    """The collective thrust setpoint (0..1) that truly hovers this airframe with its firmware:
    the allocator gives each rotor the collective, THR_MDL_FAC maps it to the hover ESC signal s, so
    the setpoint is k s^2 + (1 - k) s. MPC_THR_HOVER is what the firmware believes instead."""
    s = hover_signal(config.vehicle)
    k = config.px4.THR_MDL_FAC
    return k * s * s + (1.0 - k) * s


class FlightController:
    """PX4's rate loop, control allocation and thrust model, from the PX4 parameters `px4`.

    Raises SimConfigError for parameters it cannot fly with (a rotor geometry without authority).
    """

    def __init__(
        self, px4: Mapping[str, float], previous: FlightController | None = None, max_rate_hz: float = math.inf
    ) -> None:
        # The gyro cannot be read faster than the rigid body steps (max_rate_hz): its filters are
        # designed for the rate it is really read at.
        self.rate_hz = min(float(px4["IMU_GYRO_RATEMAX"]), max_rate_hz)
        self._filter_params = (self.rate_hz, float(px4["IMU_GYRO_CUTOFF"]), float(px4["IMU_DGYRO_CUTOFF"]))
        self.gyro_filter = AngularVelocityFilter(*self._filter_params)
        self.rate_control = RateController(px4)
        if previous is not None:
            # A parameter changed in flight: PX4 updates gains, it does not restart the loop.
            self.rate_control.carry_state_from(previous.rate_control)
            if previous._filter_params == self._filter_params:
                self.gyro_filter = previous.gyro_filter
        try:
            self.allocator = ControlAllocator(
                [px4[f"CA_ROTOR{i}_PX"] for i in range(4)],
                [px4[f"CA_ROTOR{i}_PY"] for i in range(4)],
                [px4[f"CA_ROTOR{i}_KM"] for i in range(4)],
            )
        except ValueError as e:
            raise SimConfigError(f"[px4] CA_ROTOR*: {e}") from None
        self.thrust_model_factor = float(px4["THR_MDL_FAC"])

    def update(
        self,
        gyro_frd_rad_s: tuple[float, float, float],
        dt_s: float,
        thrust_norm: float,
        rate_sp_frd_rad_s: Sequence[float] | None,
        landed: bool,
    ) -> list[float] | None:
        """One gyro sample (raw, FRD rad/s, dt_s after the last) -> the four ESC signals in PX4's
        motor order; None when the rate setpoint is None (disarmed: PX4 stops the motors and resets
        the integrator)."""
        rates, accel = self.gyro_filter.update(gyro_frd_rad_s, dt_s)
        rc = self.rate_control
        if rate_sp_frd_rad_s is None:
            rc.reset_integral()
            return None
        alloc = self.allocator
        rc.saturated_positive, rc.saturated_negative = alloc.saturated_positive, alloc.saturated_negative
        sp = (rate_sp_frd_rad_s[0], rate_sp_frd_rad_s[1], rate_sp_frd_rad_s[2])
        roll, pitch, yaw = rc.update(rates, accel, sp, dt_s, landed)
        thrusts = alloc.allocate(roll, pitch, yaw, thrust_norm)
        k = self.thrust_model_factor
        return thrusts if k == 0.0 else [thrust_model_signal(u, k) for u in thrusts]


class Multicopter:
    """An airframe flown by its firmware: rigid body + IMU + FlightController at the gyro rate.

    `set_setpoint(thrust_norm, rate_sp_frd_rad_s, landed)` is what PX4's rate loop gets (rates
    None: disarmed); `step()` advances one physics step. `quad`, `imu` and `controller` are the parts.
    """

    def __init__(self, config: SimConfig, px4: Mapping[str, float] | None = None, **quad_kwargs) -> None:
        self.quad = Quadrotor(config.vehicle, **quad_kwargs)
        self.imu = Imu(config.imu, config.vehicle.rotor_max_speed_rad_s)
        self.thrust_norm = 0.0
        self.rate_sp_frd_rad_s: tuple[float, float, float] | None = None
        self.landed = True
        self.gyro_frd_rad_s = (0.0, 0.0, 0.0)  # the last raw sample the rate loop read
        self.controller: FlightController | None = None
        self.configure(dataclasses.asdict(config.px4) if px4 is None else px4)

    def configure(self, px4: Mapping[str, float]) -> None:
        """(Re)build the firmware from PX4 parameters; SimConfigError (and nothing changed) if it
        cannot fly with them. In flight the integrator and, unless their parameters changed, the
        gyro filters carry over."""
        previous = self.controller
        controller = FlightController(px4, previous, max_rate_hz=self.quad.params.physics_rate_hz)
        self.controller = controller
        if previous is None or previous.rate_hz != controller.rate_hz:
            self._period_s = 1.0 / controller.rate_hz
            self._index = math.ceil(self.quad.t_s * controller.rate_hz - 1e-9)  # from now on: no step uncommanded
            self._next_sample_s = self._index * self._period_s
            self._last_sample_s: float | None = None

    def set_setpoint(self, thrust_norm: float, rate_sp_frd_rad_s: Sequence[float] | None, landed: bool = False) -> None:
        """Collective thrust 0..1 and body rates (FRD, rad/s; None: disarmed); `landed` freezes the
        rate integrator (PX4: landed or maybe landed)."""
        self.thrust_norm = min(max(float(thrust_norm), 0.0), 1.0)
        self.rate_sp_frd_rad_s = None if rate_sp_frd_rad_s is None else tuple(float(v) for v in rate_sp_frd_rad_s)
        self.landed = landed

    def step(self) -> None:
        quad = self.quad
        t_s = quad.t_s
        if t_s + 1e-9 >= self._next_sample_s:
            last_s = self._last_sample_s
            dt_s = self._period_s if last_s is None else t_s - last_s
            self._last_sample_s = t_s
            self._index += 1
            self._next_sample_s = self._index * self._period_s
            w0, w1, w2, w3 = quad._rotor
            mean_speed = 0.25 * (w0 + w1 + w2 + w3)
            gyro = self.imu.read_gyro(quad._w, quad.rotor_angle_rad, mean_speed, dt_s)
            self.gyro_frd_rad_s = gyro
            signals = self.controller.update(gyro, dt_s, self.thrust_norm, self.rate_sp_frd_rad_s, self.landed)
            quad.set_motor_commands(signals)
        quad.step()

    def advance(self, dt_s: float) -> int:
        """Run the whole physics steps that fit into dt_s (see Quadrotor.advance); return the count."""
        quad = self.quad
        n = int((dt_s + quad._time_left_s) / quad.dt_s + 1e-9)
        quad._time_left_s += dt_s - n * quad.dt_s
        for _ in range(n):
            self.step()
        return n
