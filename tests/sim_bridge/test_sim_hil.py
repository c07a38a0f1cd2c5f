"""HilSimulation: the same airframe, scenario, mocap and truth log, with PX4's motor outputs from outside."""

from __future__ import annotations

import numpy as np
import pytest

from sim_bridge.dynamics import GRAVITY_M_S2, hover_signal
from sim_bridge.params import load_config, override
from sim_bridge.scenario import Scenario
from sim_bridge.sensors import isa_pressure_hpa
from sim_bridge.simulation import TRUTH_COLUMNS, HilSimulation


def test_px4s_motor_outputs_fly_the_iris_in_airframe_10016s_order() -> None:
    config = load_config(airframe="iris")
    rows: list[tuple] = []
    frames: list = []
    sim = HilSimulation(config, truth_sink=rows.append, mocap_sink=frames.append, spawn_ned_m=(0.0, 0.0, -5.0))
    hover = hover_signal(config.vehicle)
    sim.set_actuator_controls([hover] * 4 + [0.0] * 12, armed=True)  # HIL_ACTUATOR_CONTROLS has 16
    sim.advance_to(0.5)  # the rotors spin up from rest, then hold the weight
    assert sim.quad.accel_ned_m_s2 == pytest.approx([0.0, 0.0, 0.0], abs=1e-6)
    assert np.allclose(sim.quad.rate_frd_rad_s, 0.0, atol=1e-12)
    # motor 1 of 10016 (index 0) is front right and spins CCW: more of it rolls left, pitches up, yaws right
    sim.set_actuator_controls([hover + 0.05, hover, hover, hover], armed=True)
    sim.advance_to(0.6)
    p, q, r = sim.quad.rate_frd_rad_s
    assert p < -0.05 and q > 0.05 and r > 0.005
    assert len(rows) == 60 and len(frames) == 60  # truth every 10 ms, mocap at 100 Hz, as standalone
    row = dict(zip(TRUTH_COLUMNS, rows[-1]))
    assert np.isnan(row["thrust_norm_cmd"]) and row["armed"] == 1 and row["esc0"] == pytest.approx(hover + 0.05)


def test_disarmed_the_motors_stop_and_it_falls_onto_the_floor() -> None:
    sim = HilSimulation(load_config(airframe="iris"), spawn_ned_m=(0.0, 0.0, -1.0))
    sim.set_actuator_controls([0.9] * 4, armed=False)
    sim.advance_to(1.5)
    assert sim.quad.on_ground and sim.quad.rotor_speed_rad_s == pytest.approx([0.0] * 4, abs=1e-6)


def test_the_imu_for_hil_sensor_reads_the_truth_with_the_airframes_bias_and_noise() -> None:
    config = load_config(airframe="iris")
    sim = HilSimulation(config)
    sim.advance_to(0.1)  # resting on the floor
    samples = [sim.read_imu(0.004) for _ in range(5000)]
    gyro, accel = np.array([g for g, _ in samples]), np.array([a for _, a in samples])
    assert gyro.mean(axis=0) == pytest.approx(config.imu.gyro_bias_rad_s, abs=3e-4)
    assert accel.mean(axis=0) == pytest.approx(np.array(config.imu.accel_bias_m_s2) + (0.0, 0.0, -GRAVITY_M_S2), abs=3e-3)
    assert gyro.std(axis=0) == pytest.approx([config.imu.gyro_noise_rad_s_per_sqrt_hz / 0.004**0.5] * 3, rel=0.05)


def test_the_scenario_follows_pxs_armed_state_and_the_hand_pushes() -> None:
    config = load_config(airframe="iris")
    sim = HilSimulation(config, Scenario.load("push_x"), spawn_ned_m=(0.0, 0.0, 0.0))
    sim.set_actuator_controls([0.9] * 4, armed=True)
    sim.advance_to(1.0)
    assert sim.scenario_t_s is not None and sim.scenario_t_s > 0.5  # took off: the scenario runs
    sim.set_manual_force((0.0, 2.0, 0.0))
    sim.step()
    assert sim.force_ext_ned_n == pytest.approx([0.0, 2.0, 0.0])
    sim.custom_mode, sim.landed_state = 0x00060000, 2  # copied from PX4's HEARTBEAT / EXTENDED_SYS_STATE
    row = dict(zip(TRUTH_COLUMNS, sim.truth_row()))
    assert (row["custom_mode"], row["landed_state"], row["fy_n"]) == (0x00060000, 2, 2.0)


def test_the_magnetometer_and_barometer_for_hil_sensor_follow_the_attitude_and_the_height() -> None:
    config = load_config(airframe="iris")
    sim = HilSimulation(config, spawn_ned_m=(0.0, 0.0, -5.0))
    sim.set_actuator_controls([hover_signal(config.vehicle)] * 4, armed=True)
    sim.advance_to(0.5)
    mags = np.array([sim.read_mag(0.01) for _ in range(2000)])
    assert mags.mean(axis=0) == pytest.approx(config.mag.field_ned_gauss, abs=2e-4)  # level, nose north
    pressure, altitude, _ = np.array([sim.read_baro(0.02) for _ in range(2000)]).mean(axis=0)
    assert altitude == pytest.approx(config.baro.ground_altitude_amsl_m + 5.0, abs=0.1)
    assert pressure == pytest.approx(isa_pressure_hpa(config.baro.ground_altitude_amsl_m + 5.0), abs=0.01)
    # their noise streams are their own: reading them leaves the IMU's untouched
    a, b = HilSimulation(config), HilSimulation(config)
    b.read_mag(0.01)
    b.read_baro(0.02)
    assert a.read_imu(0.004) == b.read_imu(0.004)


def test_the_imu_reads_the_mean_over_its_interval_so_a_touchdowns_deceleration_is_never_lost() -> None:
    config = load_config(airframe="iris")
    for key in ("accel_bias_m_s2", "gyro_bias_rad_s"):
        config = override(config, "imu", key, (0.0, 0.0, 0.0))
    for key in ("accel_noise_m_s2_per_sqrt_hz", "gyro_noise_rad_s_per_sqrt_hz"):
        config = override(config, "imu", key, 0.0)
    for phase_steps in range(4):  # whichever physics step of the 4 ms interval the impact falls on
        sim = HilSimulation(config, spawn_ned_m=(0.0, 0.0, -0.3 - 0.001 * phase_steps))
        sim.set_actuator_controls([0.0] * 4, armed=False)
        delta_v = 0.0  # what an estimator integrating the readings makes of the fall: it ends at rest
        for _ in range(150):  # 0.6 s: the 0.25 s fall, the impact, resting
            sim.advance_to(sim.t_s + 0.004)
            _, accel = sim.read_imu(0.004)
            delta_v += (accel[2] + GRAVITY_M_S2) * 0.004
        assert sim.quad.on_ground
        assert delta_v == pytest.approx(0.0, abs=1e-9)  # the impact's -2.4 m/s is all there
