"""The compiled inner loop (sim_bridge.kernel) flies as the plain-float Python step did
(tests/sim_bridge/python_reference.py): over the same scripted flights, with pushes, a hand, a
parameter change in the air, a saturating manoeuvre, take-off and landing, the truth rows, IMU
samples and mocap frames agree to rounding."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from python_reference import HilSimulation as ReferenceHilSimulation
from python_reference import Simulation as ReferenceSimulation

from sim_bridge.flight_controller import true_hover_thrust_norm
from sim_bridge.params import SimConfig
from sim_bridge.scenario import Push, Scenario
from sim_bridge.simulation import HilSimulation, Simulation

OFFBOARD_MAIN = 6
# Overlapping pushes with and without ramps, torques too; times after take-off.
PUSHES = Scenario(
    name="kernel",
    pushes=(
        Push(0.3, 1.5, (1.5, -0.5, -2.0), (0.02, -0.01, 0.005), ramp_s=0.3),
        Push(1.0, 1.0, (-0.8, 0.3, 1.0)),
        Push(3.0, 2.0, (0.0, 1.2, 0.5), (0.0, 0.0, -0.01), ramp_s=0.5),
    ),
)


def _max_relative_difference(a, b) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape
    assert np.array_equal(np.isnan(a), np.isnan(b))
    a, b = np.nan_to_num(a), np.nan_to_num(b)
    return float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1.0), initial=0.0))


def _fly(sim, config: SimConfig) -> tuple[list, list, list]:
    """A whole flight at 100 Hz of setpoints: disarmed on the floor, OFFBOARD, climb, hover with
    rate commands, a hand, a saturating burst, a parameter change, then AUTO.LAND to the disarm."""
    rows, frames, imu = [], [], []
    sim.truth_sink, sim.mocap_sink = rows.append, frames.append
    bias = config.imu.gyro_bias_rad_s
    hover = true_hover_thrust_norm(config)

    def fly(duration_s: float, thrust: float, rates=(0.0, 0.0, 0.0), period_s: float = 0.01) -> None:
        end_s = sim.t_s + duration_s
        while sim.t_s < end_s - 1e-9:
            t_s = sim.t_s
            sim.on_setpoint(thrust, [b + r * math.sin(7.0 * t_s + k) for k, (b, r) in enumerate(zip(bias, rates))])
            sim.advance_to(t_s + period_s)
            imu.append(sim.imu_sample())

    fly(1.2, 0.0)
    assert sim.command(mavlink.MAV_CMD_DO_SET_MODE, (1, OFFBOARD_MAIN, 0, 0, 0, 0, 0)) == mavlink.MAV_RESULT_ACCEPTED
    assert sim.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0)) == mavlink.MAV_RESULT_ACCEPTED
    fly(0.6, 0.65)
    fly(0.35, 0.3)
    fly(2.0, hover, rates=(0.3, 0.2, 0.5), period_s=0.0137)  # advance_to off the autopilot's and mocap's grid
    sim.set_manual_force((0.5, -1.0, -0.8))
    fly(0.5, hover, rates=(0.1, 0.1, 0.1))
    sim.set_manual_force((0.0, 0.0, 0.0))
    fly(0.3, 0.97, rates=(4.0, -4.0, 3.0))  # the allocator saturates
    sim.set_param("MC_ROLLRATE_P", 0.12)
    sim.set_param("IMU_GYRO_CUTOFF", 30.0)  # the filters restart
    fly(2.0, hover, rates=(0.2, 0.0, 0.1))
    assert sim.command(mavlink.MAV_CMD_NAV_LAND, (0, 0, 0, 0, 0, 0, 0)) == mavlink.MAV_RESULT_ACCEPTED
    fly(14.0, hover)
    return rows, frames, imu


def test_the_compiled_simulation_flies_as_the_python_step(config: SimConfig) -> None:
    for delay_s in (0.0, 0.25):
        new = Simulation(config, PUSHES, scenario_delay_s=delay_s, spawn_ned_m=(1.0, -2.0, 0.0))
        reference = ReferenceSimulation(config, PUSHES, scenario_delay_s=delay_s, spawn_ned_m=(1.0, -2.0, 0.0))
        rows, frames, imu = _fly(new, config)
        ref_rows, ref_frames, ref_imu = _fly(reference, config)
        assert not new.autopilot.armed and new.quad.on_ground  # landed and disarmed
        assert max(row[-1] for row in ref_rows) > 1 and min(row[3] for row in ref_rows) < -1.0  # it flew
        assert any(row[17] != 0.0 for row in ref_rows)  # pushed
        differences = {
            "truth": _max_relative_difference(rows, ref_rows),
            "imu": _max_relative_difference([(t, *a, *g) for t, a, g in imu], [(t, *a, *g) for t, a, g in ref_imu]),
            "mocap": _max_relative_difference(
                [(f.sequence, f.capture_t_s, *f.position_ned_m, *f.quat_wxyz) for f in frames],
                [(f.sequence, f.capture_t_s, *f.position_ned_m, *f.quat_wxyz) for f in ref_frames],
            ),
        }
        print(f"delay {delay_s} s: max relative difference {differences}")
        assert max(differences.values()) <= 1e-12, differences


def test_the_compiled_hil_simulation_flies_as_the_python_step(config: SimConfig) -> None:
    def fly(sim) -> tuple[list, list]:
        rows, readings = [], []
        sim.truth_sink = rows.append
        for k in range(2500):  # 10 s at PX4's 250 Hz HIL rate
            t_s = k * 0.004
            armed = 0.5 <= t_s < 6.0
            u = 0.75 if t_s < 2.0 else 0.58 + 0.05 * math.sin(3.0 * t_s)
            sim.set_actuator_controls([u + 0.01 * i * math.sin(5.0 * t_s + i) for i in range(4)] + [0.0] * 12, armed)
            if 3.0 <= t_s < 3.5:
                sim.set_manual_force((1.0, 0.0, -0.5))
            elif t_s >= 3.5:
                sim.set_manual_force((0.0, 0.0, 0.0))
            sim.advance_to(t_s + 0.004)
            gyro, accel = sim.read_imu(0.004)
            readings.append((*gyro, *accel, *sim.read_mag(0.004), *sim.read_baro(0.004)))
        return rows, readings

    rows, readings = fly(HilSimulation(config, PUSHES))
    ref_rows, ref_readings = fly(ReferenceHilSimulation(config, PUSHES))
    assert min(row[3] for row in ref_rows) < -1.0 and ref_rows[-1][3] == 0.0  # up and down again
    assert _max_relative_difference(rows, ref_rows) <= 1e-12
    assert _max_relative_difference(readings, ref_readings) <= 1e-12


@pytest.mark.parametrize("name", ["quad_step", "multicopter_step", "run", "fc_update", "allocate"])
def test_the_kernel_refuses_other_types_instead_of_compiling_again(name: str) -> None:
    from sim_bridge import kernel

    function = getattr(kernel, name)
    assert len(function.signatures) == 1
    with pytest.raises(TypeError):
        function(*([[0.0]] * len(function.signatures[0])))
