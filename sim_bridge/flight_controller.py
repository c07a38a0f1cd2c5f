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

import numpy as np

from sim_bridge import kernel
from sim_bridge.allocation import ControlAllocator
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

    Its parts' constants and states are slices of two float64 arrays, `_c` and `_x`, which the
    compiled rate loop (sim_bridge.kernel) takes whole. Raises SimConfigError for parameters it
    cannot fly with (a rotor geometry without authority).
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
                self.gyro_filter._x[:] = previous.gyro_filter._x
        try:
            self.allocator = ControlAllocator(
                [px4[f"CA_ROTOR{i}_PX"] for i in range(4)],
                [px4[f"CA_ROTOR{i}_PY"] for i in range(4)],
                [px4[f"CA_ROTOR{i}_KM"] for i in range(4)],
            )
        except ValueError as e:
            raise SimConfigError(f"[px4] CA_ROTOR*: {e}") from None
        self.thrust_model_factor = float(px4["THR_MDL_FAC"])
        parts = (self.gyro_filter, self.rate_control, self.allocator)
        self._c = np.concatenate([p._c for p in parts] + [[self.thrust_model_factor]])
        self._x = np.concatenate([p._x for p in parts])
        assert self._c.shape == (kernel.FC_CONSTANTS,) and self._x.shape == (kernel.FC_SIZE,)
        for part, c0, x0 in zip(parts, (kernel.FC_FILTER, kernel.FC_RATE, kernel.FC_ALLOC), (kernel.FS_FILTER, kernel.FS_RATE, kernel.FS_ALLOC)):
            part._c = self._c[c0:c0 + part._c.shape[0]]
            part._x = self._x[x0:x0 + part._x.shape[0]]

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
        g0, g1, g2 = gyro_frd_rad_s
        sp = (0.0, 0.0, 0.0) if rate_sp_frd_rad_s is None else rate_sp_frd_rad_s
        on, *signals = kernel.fc_update(self._x, self._c, float(g0), float(g1), float(g2), float(dt_s), float(thrust_norm),
                                        float(sp[0]), float(sp[1]), float(sp[2]), rate_sp_frd_rad_s is not None, bool(landed))
        return signals if on else None


class Multicopter:
    """An airframe flown by its firmware: rigid body + IMU + FlightController at the gyro rate.

    `set_setpoint(thrust_norm, rate_sp_frd_rad_s, landed)` is what PX4's rate loop gets (rates
    None: disarmed); `step()` advances one physics step. `quad`, `imu` and `controller` are the parts.
    The gyro schedule and the setpoint are the float64 array `_m` the compiled step reads.
    """

    def __init__(self, config: SimConfig, px4: Mapping[str, float] | None = None, **quad_kwargs) -> None:
        self.quad = Quadrotor(config.vehicle, **quad_kwargs)
        self.imu = Imu(config.imu, config.vehicle.rotor_max_speed_rad_s)
        self._m = np.zeros(kernel.MC_SIZE)
        self._m[kernel.MC_LANDED] = 1.0
        self.controller: FlightController | None = None
        self.configure(dataclasses.asdict(config.px4) if px4 is None else px4)

    @property
    def thrust_norm(self) -> float:
        return float(self._m[kernel.MC_THRUST])

    @property
    def rate_sp_frd_rad_s(self) -> tuple[float, float, float] | None:
        m = self._m
        return tuple(m[kernel.MC_RATE_SP:kernel.MC_RATE_SP + 3].tolist()) if m[kernel.MC_ARMED] else None

    @property
    def landed(self) -> bool:
        return bool(self._m[kernel.MC_LANDED])

    @landed.setter
    def landed(self, value: bool) -> None:
        self._m[kernel.MC_LANDED] = 1.0 if value else 0.0

    @property
    def gyro_frd_rad_s(self) -> tuple[float, float, float]:
        """The last raw sample the rate loop read."""
        g0, g1, g2 = self._m[kernel.MC_GYRO:kernel.MC_GYRO + 3].tolist()
        return g0, g1, g2

    def configure(self, px4: Mapping[str, float]) -> None:
        """(Re)build the firmware from PX4 parameters; SimConfigError (and nothing changed) if it
        cannot fly with them. In flight the integrator and, unless their parameters changed, the
        gyro filters carry over."""
        previous = self.controller
        controller = FlightController(px4, previous, max_rate_hz=self.quad.params.physics_rate_hz)
        self.controller = controller
        if previous is None or previous.rate_hz != controller.rate_hz:
            m = self._m
            m[kernel.MC_PERIOD] = period_s = 1.0 / controller.rate_hz
            index = math.ceil(self.quad.t_s * controller.rate_hz - 1e-9)  # from now on: no step uncommanded
            m[kernel.MC_INDEX] = index
            m[kernel.MC_NEXT_SAMPLE] = index * period_s
            m[kernel.MC_LAST_SAMPLE] = math.nan

    def set_setpoint(self, thrust_norm: float, rate_sp_frd_rad_s: Sequence[float] | None, landed: bool = False) -> None:
        """Collective thrust 0..1 and body rates (FRD, rad/s; None: disarmed); `landed` freezes the
        rate integrator (PX4: landed or maybe landed)."""
        m = self._m
        m[kernel.MC_THRUST] = min(max(float(thrust_norm), 0.0), 1.0)
        if rate_sp_frd_rad_s is None:
            m[kernel.MC_ARMED] = 0.0
        else:
            m[kernel.MC_ARMED] = 1.0
            m[kernel.MC_RATE_SP:kernel.MC_RATE_SP + 3] = [float(v) for v in rate_sp_frd_rad_s]
        m[kernel.MC_LANDED] = 1.0 if landed else 0.0

    def step(self) -> None:
        gyro = self.imu.gyro.normals
        gyro.refill()
        controller, quad = self.controller, self.quad
        kernel.multicopter_step(quad._q, quad._qc, self._m, controller._c, controller._x, self.imu.gyro_constants, gyro.block, gyro.at)
        if quad._q[kernel.EVENTS]:
            quad.finish_step()

    def advance(self, dt_s: float) -> int:
        """Run the whole physics steps that fit into dt_s (see Quadrotor.advance); return the count."""
        quad = self.quad
        n = int((dt_s + quad._time_left_s) / quad.dt_s + 1e-9)
        quad._time_left_s += dt_s - n * quad.dt_s
        for _ in range(n):
            self.step()
        return n
