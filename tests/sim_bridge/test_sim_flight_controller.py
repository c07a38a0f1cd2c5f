"""The onboard firmware (PX4's rate loop, allocation and THR_MDL_FAC from the PX4 parameters) flying
each airframe on its IMU's gyro."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sim_bridge.allocation import thrust_model_signal
from sim_bridge.dynamics import hover_rotor_speed_rad_s, hover_signal
from sim_bridge.flight_controller import FlightController, Multicopter, true_hover_thrust_norm
from sim_bridge.params import SimConfig, SimConfigError, load_config, override
from sim_bridge.simulation import Simulation

AIRFRAMES = ("quad", "small", "heavy", "iris")

def test_a_rotor_geometry_without_authority_is_refused_and_nothing_changes(config: SimConfig) -> None:
    params = dataclasses.asdict(config.px4)
    with pytest.raises(SimConfigError, match=r"^\[px4\] CA_ROTOR\*: the rotors cannot make roll, pitch and yaw"):
        FlightController({**params, **{f"CA_ROTOR{i}_PX": 0.0 for i in range(4)}, **{f"CA_ROTOR{i}_PY": 0.0 for i in range(4)}})
    sim = Simulation(config)
    sim.set_param("CA_ROTOR2_KM", 0.05)  # a wrong spin direction: yaw is still to be had
    controller = sim.vehicle.controller
    with pytest.raises(SimConfigError):
        sim.set_param("CA_ROTOR3_KM", 0.05)  # all four alike: yaw torque would be thrust
    assert sim.autopilot.px4["CA_ROTOR3_KM"] == -0.05 and sim.vehicle.controller is controller


def test_the_firmware_sends_the_thrust_model_inverse_of_its_allocation(config: SimConfig) -> None:
    params = dataclasses.asdict(override(config, "px4", "THR_MDL_FAC", 0.4).px4)
    fc = FlightController(params)
    allocation = FlightController(dataclasses.asdict(config.px4))
    gyro, sp = (0.01, -0.02, 0.005), (0.2, -0.1, 0.05)
    signals = fc.update(gyro, 0.0025, 0.6, sp, landed=False)
    rel_thrust = allocation.update(gyro, 0.0025, 0.6, sp, landed=False)
    assert signals == pytest.approx([thrust_model_signal(u, 0.4) for u in rel_thrust], abs=1e-12)
    assert fc.update(gyro, 0.0025, 0.6, None, landed=False) is None  # disarmed: motors off


def test_the_rate_loop_runs_at_imu_gyro_ratemax() -> None:
    for airframe, rate_hz in (("quad", 400), ("small", 800), ("iris", 250)):
        vehicle = Multicopter(load_config(airframe=airframe), position_ned_m=(0.0, 0.0, -5.0))
        gyro_reads = []
        for _ in range(1000):
            t_s, last = vehicle.quad.t_s, vehicle.gyro_frd_rad_s
            vehicle.step()
            if vehicle.gyro_frd_rad_s != last:  # a new (noisy) sample was read
                gyro_reads.append(t_s)
        assert len(gyro_reads) == rate_hz
        assert set(np.round(np.diff(gyro_reads), 6)) <= {round(math.floor(1000 / rate_hz) / 1000, 6), round(math.ceil(1000 / rate_hz) / 1000, 6)}
    # faster than the physics: every step, with the filters designed for the physics rate
    fast = Multicopter(override(load_config(), "px4", "IMU_GYRO_RATEMAX", 2000), position_ned_m=(0.0, 0.0, -5.0))
    assert fast.controller.rate_hz == 1000.0


def hovering(config: SimConfig) -> Multicopter:
    """In the air, rotors at hover speed, holding the true hover thrust with the gyro bias commanded
    (so that the true rates are zero: PX4 flies on the biased gyro, there is no EKF here)."""
    vehicle = Multicopter(config, position_ned_m=(0.0, 0.0, -5.0), rotor_speed_rad_s=hover_rotor_speed_rad_s(config.vehicle))
    vehicle.set_setpoint(true_hover_thrust_norm(config), config.imu.gyro_bias_rad_s)
    return vehicle


def fly(vehicle: Multicopter, duration_s: float) -> None:
    for _ in range(round(duration_s / vehicle.quad.dt_s)):
        vehicle.step()


@pytest.mark.parametrize("airframe", AIRFRAMES)
def test_each_airframe_hovers_at_its_true_hover_thrust(airframe: str) -> None:
    config = load_config(airframe=airframe)
    vehicle = hovering(config)
    fly(vehicle, 3.0)
    assert np.abs(vehicle.quad.position_ned_m - (0.0, 0.0, -5.0)).max() < 0.1
    assert np.abs(vehicle.quad.velocity_ned_m_s).max() < 0.05
    assert np.mean(vehicle.quad.motor_commands) == pytest.approx(hover_signal(config.vehicle), abs=0.005)
    assert abs(true_hover_thrust_norm(config) - config.px4.MPC_THR_HOVER) > 0.03  # not what the firmware believes


@pytest.mark.parametrize("airframe", AIRFRAMES)
def test_a_rate_command_about_each_axis_gives_that_rate_with_px4s_motor_order(airframe: str) -> None:
    config = load_config(airframe=airframe)
    bias = np.array(config.imu.gyro_bias_rad_s)
    # the rotors that speed up for + roll (left: 1, 2), + pitch (front: 0, 2), + yaw (CCW: 0, 1)
    faster = ((1, 2), (0, 2), (0, 1))
    for axis in range(3):
        vehicle = hovering(config)
        fly(vehicle, 0.2)
        command = bias.copy()
        command[axis] += 0.5
        vehicle.set_setpoint(true_hover_thrust_norm(config), command)
        fly(vehicle, 0.006)  # a few gyro samples: the P term is pushing
        signals = np.array(vehicle.quad.motor_commands)
        slower = [i for i in range(4) if i not in faster[axis]]
        assert signals[list(faster[axis])].min() > signals[slower].max(), (axis, signals)
        fly(vehicle, 0.6 if axis < 2 else 1.5)
        rates = vehicle.quad.rate_frd_rad_s
        assert rates[axis] == pytest.approx(0.5, abs=0.1), (axis, rates)
        others = [i for i in range(3) if i != axis]
        assert np.abs(rates[others]).max() < 0.1


def test_the_integrator_removes_a_steady_disturbance_torque() -> None:
    config = load_config()
    offsets = {}
    for gain in (0.2, 0.0):  # PX4's MC_ROLLRATE_I, and none
        c = override(config, "px4", "MC_ROLLRATE_I", gain)
        vehicle = hovering(c)
        vehicle.quad.set_external((0.0, 0.0, 0.0), (0.03, 0.0, 0.0))  # an off-centre payload, N m about x
        fly(vehicle, 6.0)
        offsets[gain] = vehicle.quad.rate_frd_rad_s[0]
    assert abs(offsets[0.0]) > 0.05  # P alone leaves a rate error (the vehicle keeps rolling)
    assert abs(offsets[0.2]) < 0.1 * abs(offsets[0.0])


def test_a_gain_set_in_flight_takes_effect_and_keeps_the_integrator(config: SimConfig) -> None:
    sim = Simulation(config)
    sim.vehicle.controller.rate_control.integral = [0.05, -0.02, 0.01]
    sim.set_param("MC_ROLLRATE_P", 0.1)
    assert sim.vehicle.controller.rate_control._p[0] == pytest.approx(0.1)
    assert sim.vehicle.controller.rate_control.integral == [0.05, -0.02, 0.01]
    assert sim.autopilot.get_param("MC_ROLLRATE_P") == 0.1
