"""The whole simulated vehicle without I/O: rigid body + onboard autopilot + scenario + a hand.

Pure and clock-injected: `t_s` is simulation time in seconds since start, advanced in the rigid
body's fixed steps. The autopilot runs every `1 / AUTOPILOT_RATE_HZ`; the ground-truth sink gets a
row every 10 ms and the mocap sink a frame at the mocap rate. `vehicle.py` drives this in real time;
a lockstep test harness can drive it directly. Frames: world NED, body FRD.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from sim_bridge.autopilot import AUTOPILOT_RATE_HZ, Autopilot, EstimatedState
from sim_bridge.dynamics import Quadrotor
from sim_bridge.mocap import MocapFrame, MocapModel
from sim_bridge.params import SimConfig
from sim_bridge.scenario import Scenario, ScenarioClock

TRUTH_PERIOD_S = 0.01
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
    "thrust_norm_cmd", "armed", "custom_mode", "landed_state",
)  # fmt: skip

TruthSink = Callable[[tuple[float, ...]], None]
MocapSink = Callable[[MocapFrame], None]


class Simulation:
    """Advance with `advance_to(t_s)` or `step()`; feed it setpoints and commands in between."""

    def __init__(
        self,
        config: SimConfig,
        scenario: Scenario | None = None,
        truth_sink: TruthSink | None = None,
        mocap_sink: MocapSink | None = None,
    ) -> None:
        self.config = config
        self.quad = Quadrotor(config.vehicle)
        self.autopilot = Autopilot(config.px4, config.autopilot)
        self.mocap = MocapModel(config.mocap)
        self.scenario = scenario
        self.scenario_clock = ScenarioClock(scenario.time_reference if scenario else "takeoff")
        self.scenario_t_s: float | None = None
        self.truth_sink = truth_sink
        self.mocap_sink = mocap_sink
        self.manual_force_ned_n = np.zeros(3)
        self.force_ext_ned_n = np.zeros(3)
        self.torque_ext_frd_nm = np.zeros(3)
        self._autopilot_every_steps = max(1, round(config.vehicle.physics_rate_hz / AUTOPILOT_RATE_HZ))
        self._next_truth_s = TRUTH_PERIOD_S

    @property
    def t_s(self) -> float:
        return self.quad.t_s

    def set_manual_force(self, force_ned_n: Sequence[float]) -> None:
        """A hand on the vehicle (world NED, N), added to the scenario's force until changed."""
        self.manual_force_ned_n = np.array(force_ned_n, dtype=float)

    def on_setpoint(self, thrust_norm: float | None, rate_cmd_frd_rad_s: Sequence[float]) -> None:
        self.autopilot.on_setpoint(self.t_s, thrust_norm, rate_cmd_frd_rad_s)

    def command(self, command_id: int, params: Sequence[float]) -> int | None:
        return self.autopilot.command(self.t_s, command_id, params)

    def advance_to(self, t_s: float) -> int:
        """Run fixed steps until simulation time reaches t_s (to within half a step); return the count."""
        n = int((t_s - self.quad.t_s) / self.quad.dt_s + 0.5)
        for _ in range(n):
            self.step()
        return max(n, 0)

    def step(self) -> None:
        quad, autopilot = self.quad, self.autopilot
        t_s = quad.t_s
        if quad.steps % self._autopilot_every_steps == 0:
            est = EstimatedState(quad.position_ned_m, quad.velocity_ned_m_s, quad.r_frd_to_ned, quad.on_ground)
            cmd = autopilot.update(t_s, est)
            quad.set_command(cmd.thrust_norm, cmd.rate_cmd_frd_rad_s)
        self.scenario_t_s = self.scenario_clock.update(t_s, autopilot.armed, -quad.position_ned_m[2])
        if self.scenario is not None:
            force_n, torque_nm = self.scenario.force_at(self.scenario_t_s)
            self.force_ext_ned_n = force_n + self.manual_force_ned_n
            self.torque_ext_frd_nm = torque_nm
        else:
            self.force_ext_ned_n = self.manual_force_ned_n
        quad.set_external(self.force_ext_ned_n, self.torque_ext_frd_nm)
        quad.step()
        if self.truth_sink is not None and quad.t_s + 1e-9 >= self._next_truth_s:
            self._next_truth_s += TRUTH_PERIOD_S
            self.truth_sink(self.truth_row())
        if self.mocap_sink is not None and self.mocap.due(quad.t_s):
            self.mocap_sink(self.mocap.capture(quad.t_s, quad.position_ned_m, quad.r_frd_to_ned))

    def truth_row(self) -> tuple[float, ...]:
        """The current ground truth, in the order of TRUTH_COLUMNS."""
        quad, autopilot = self.quad, self.autopilot
        qx, qy, qz, qw = quad.attitude.as_quat(canonical=True)
        return (
            quad.t_s,
            *quad.position_ned_m,
            *quad.velocity_ned_m_s,
            *quad.accel_ned_m_s2,
            qw, qx, qy, qz,
            *quad.rate_frd_rad_s,
            *self.force_ext_ned_n,
            *self.torque_ext_frd_nm,
            quad.thrust_norm_cmd,
            int(autopilot.armed),
            autopilot.custom_mode,
            autopilot.landed_state,
        )  # fmt: skip
