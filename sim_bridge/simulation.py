"""The whole simulated vehicle without I/O: rigid body + onboard autopilot + scenario + a hand.

Pure and clock-injected: `t_s` is simulation time in seconds since start, advanced in the rigid
body's fixed steps. The autopilot runs every `1 / AUTOPILOT_RATE_HZ`; the ground-truth sink gets a
row every 10 ms and the mocap sink a frame at the mocap rate. `vehicle.py` drives this in real time;
a lockstep test harness can drive it directly. Frames: world NED, body FRD.

The step runs at the physics rate for every simulated vehicle, so it avoids numpy and scipy on its
path: the external force is handed to the rigid body only when it changes, the scenario's pushes
are evaluated on plain floats, the autopilot gets a lazy view of the state (numpy arrays only if its
AUTO controller reads them) and the motors a new command only when the autopilot's changed.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from sim_bridge.autopilot import AUTOPILOT_RATE_HZ, Autopilot
from sim_bridge.dynamics import Quadrotor, quat_wxyz_from_matrix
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


class _StateView:
    """The autopilot's estimate (EstimatedState's fields) read from the rigid body when asked."""

    __slots__ = ("_quad",)

    def __init__(self, quad: Quadrotor) -> None:
        self._quad = quad

    @property
    def position_ned_m(self) -> np.ndarray:
        return np.array(self._quad._p)

    @property
    def velocity_ned_m_s(self) -> np.ndarray:
        return np.array(self._quad._v)

    @property
    def r_frd_to_ned(self) -> np.ndarray:
        return np.array(self._quad._r).reshape(3, 3)

    @property
    def on_ground(self) -> bool:
        return self._quad.on_ground


class Simulation:
    """Advance with `advance_to(t_s)` or `step()`; feed it setpoints and commands in between.

    `spawn_ned_m`: where the vehicle starts (on the floor: z is clamped to 0 by the floor).
    `scenario_delay_s`: the scenario runs this much later than its time reference (a fleet's stagger).
    """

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
        self.config = config
        self.quad = Quadrotor(config.vehicle, position_ned_m=spawn_ned_m)
        self.spawn_ned_m = (float(spawn_ned_m[0]), float(spawn_ned_m[1]), float(spawn_ned_m[2]))
        self.autopilot = Autopilot(config.px4, config.autopilot)
        self.mocap = MocapModel(config.mocap)
        self.scenario = scenario
        self.scenario_clock = ScenarioClock(scenario.time_reference if scenario else "takeoff")
        self.scenario_delay_s = float(scenario_delay_s)
        self.truth_sink = truth_sink
        self.mocap_sink = mocap_sink
        self._manual = (0.0, 0.0, 0.0)
        self._force = (0.0, 0.0, 0.0)  # scenario + manual, world NED: what the last step applied
        self._torque = (0.0, 0.0, 0.0)
        # (start, end, ramp, fx, fy, fz, tx, ty, tz) of each push, for Scenario.force_at's arithmetic on floats
        self._pushes = tuple((p.start_s, p.end_s, p.ramp_s, *p.force_n, *p.torque_nm) for p in scenario.pushes) if scenario else ()
        self._pushes_from_s = min((p[0] for p in self._pushes), default=0.0)  # no push outside this window
        self._pushes_to_s = max((p[1] for p in self._pushes), default=0.0)
        self._autopilot_every_steps = max(1, round(config.vehicle.physics_rate_hz / AUTOPILOT_RATE_HZ))
        self._next_truth_s = TRUTH_PERIOD_S
        self._state = _StateView(self.quad)
        self._last_cmd = None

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
        return np.array(self._manual)

    @property
    def force_ext_ned_n(self) -> np.ndarray:
        """Scenario + manual external force (world NED, N) of the last step."""
        return np.array(self._force)

    @property
    def torque_ext_frd_nm(self) -> np.ndarray:
        """Scenario external torque (body FRD, N m) of the last step."""
        return np.array(self._torque)

    def set_manual_force(self, force_ned_n: Sequence[float]) -> None:
        """A hand on the vehicle (world NED, N), added to the scenario's force until changed."""
        fx, fy, fz = (float(v) for v in force_ned_n)
        self._manual = (fx, fy, fz)

    def on_setpoint(self, thrust_norm: float | None, rate_cmd_frd_rad_s: Sequence[float]) -> None:
        self.autopilot.on_setpoint(self.t_s, thrust_norm, rate_cmd_frd_rad_s)

    def command(self, command_id: int, params: Sequence[float]) -> int | None:
        return self.autopilot.command(self.t_s, command_id, params)

    def advance_to(self, t_s: float) -> int:
        """Run fixed steps until simulation time reaches t_s (to within half a step); return the count."""
        n = int((t_s - self.quad.t_s) / self.quad.dt_s + 0.5)
        step = self.step
        for _ in range(n):
            step()
        return max(n, 0)

    def _scenario_force(self, t_s: float | None) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """Scenario.force_at on floats, the same arithmetic (0 + sum of weight x force of active pushes)."""
        fx = fy = fz = tx = ty = tz = 0.0
        if t_s is not None and self._pushes_from_s < t_s < self._pushes_to_s:
            for start, end, ramp, px, py, pz, qx, qy, qz in self._pushes:
                if t_s <= start or t_s >= end:
                    continue
                w = 1.0 if ramp <= 0.0 else min(1.0, (t_s - start) / ramp, (end - t_s) / ramp)
                if w > 0.0:
                    fx += w * px
                    fy += w * py
                    fz += w * pz
                    tx += w * qx
                    ty += w * qy
                    tz += w * qz
        return (fx, fy, fz), (tx, ty, tz)

    def step(self) -> None:
        quad = self.quad
        t_s = quad.t_s
        if quad.steps % self._autopilot_every_steps == 0:
            cmd = self.autopilot.update(t_s, self._state)
            if cmd is not self._last_cmd:  # commands are immutable: the same one needs no update
                self._last_cmd = cmd
                quad.set_command(cmd.thrust_norm, cmd.rate_cmd_frd_rad_s)
        clock = self.scenario_clock
        if clock.origin_s is None:  # before the time reference (take-off): watch for it
            clock.update(t_s, self.autopilot.armed, -quad._p[2])
        if self._pushes:
            force, torque = self._scenario_force(self.scenario_t_s)
            manual = self._manual
            force = (force[0] + manual[0], force[1] + manual[1], force[2] + manual[2])
        else:
            force, torque = self._manual, self._torque
        if force is not self._force:
            if force != self._force or torque != self._torque:
                quad._f_ext = list(force)
                quad._tau_ext = list(torque)
            self._force, self._torque = force, torque
        quad.step()
        t_s = quad.t_s
        if self.truth_sink is not None and t_s + 1e-9 >= self._next_truth_s:
            self._next_truth_s += TRUTH_PERIOD_S
            self.truth_sink(self.truth_row())
        mocap = self.mocap
        if t_s + 1e-9 >= mocap._next_capture_s and self.mocap_sink is not None:  # mocap.due(t_s)
            self.mocap_sink(mocap.capture_floats(t_s, quad._p, quad._r))

    def truth_row(self) -> tuple[float, ...]:
        """The current ground truth, in the order of TRUTH_COLUMNS."""
        quad, autopilot = self.quad, self.autopilot
        qw, qx, qy, qz = quat_wxyz_from_matrix(quad._r)
        return (
            quad.t_s,
            *quad._p,
            *quad._v,
            *quad._a,
            qw, qx, qy, qz,
            *quad._w,
            *self._force,
            *self._torque,
            quad.thrust_norm_cmd,
            int(autopilot.armed),
            autopilot.custom_mode,
            autopilot.landed_state,
        )  # fmt: skip
