"""Rotor-level rigid body (world NED, body FRD): hover, thrust ~ speed^2, motor lag, drag, torque
signs per rotor, floor contact, forces, attitude integration and cost."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sim_bridge.dynamics import (
    GEAR_DECEL_M_S2,
    GRAVITY_M_S2,
    Quadrotor,
    hover_rotor_speed_rad_s,
    hover_signal,
    rotate_body,
    thrust_coefficient_n_s2,
)
from sim_bridge.params import SimConfig, VehicleParams, load_config
from sim_bridge.scenario import Scenario
from sim_bridge.simulation import TRUTH_COLUMNS, Simulation

AIRFRAMES = ("quad", "small", "heavy", "iris")


def hovering(params: VehicleParams, altitude_m: float = 2.0) -> Quadrotor:
    """In the air at rest, rotors at the hover speed, all four ESCs at the true hover signal."""
    quad = Quadrotor(params, position_ned_m=(0.0, 0.0, -altitude_m), rotor_speed_rad_s=hover_rotor_speed_rad_s(params))
    quad.set_motor_commands([hover_signal(params)] * 4)
    return quad


def run(quad: Quadrotor, duration_s: float) -> None:
    for _ in range(round(duration_s / quad.dt_s)):
        quad.step()


@pytest.mark.parametrize("airframe", AIRFRAMES)
def test_the_true_hover_signal_holds_altitude_and_attitude(airframe: str) -> None:
    v = load_config(airframe=airframe).vehicle
    quad = hovering(v)
    run(quad, 5.0)
    assert quad.position_ned_m == pytest.approx([0.0, 0.0, -2.0], abs=1e-9)
    assert np.allclose(quad.rate_frd_rad_s, 0.0, atol=1e-12) and np.allclose(quad.torque_frd_nm, 0.0, atol=1e-12)
    assert quad.thrust_n == pytest.approx(v.mass_kg * GRAVITY_M_S2, rel=1e-12)
    # 1 % more signal climbs: the hover signal is not a plateau
    quad.set_motor_commands([hover_signal(v) * 1.01] * 4)
    run(quad, 1.0)
    assert quad.position_ned_m[2] < -2.05


def test_thrust_is_quadratic_in_rotor_speed_and_not_linear_in_the_signal() -> None:
    v = load_config().vehicle
    thrusts = {}
    for signal in (0.0, 0.25, 0.5, 0.75, 1.0):
        quad = Quadrotor(v, position_ned_m=(0.0, 0.0, -50.0))
        quad.set_motor_commands([signal] * 4)
        run(quad, 0.5)  # > 10 time constants
        speed = v.rotor_idle_speed_rad_s + (v.rotor_max_speed_rad_s - v.rotor_idle_speed_rad_s) * signal
        assert quad.rotor_speed_rad_s == pytest.approx([speed] * 4, rel=1e-6)
        assert quad.rotor_thrust_n == pytest.approx([thrust_coefficient_n_s2(v) * speed**2] * 4, rel=1e-6)
        thrusts[signal] = quad.thrust_n
    assert thrusts[1.0] == pytest.approx(4 * v.thrust_efficiency * v.rotor_max_thrust_n, rel=1e-6)
    assert thrusts[0.0] > 0.0  # armed at signal 0 the rotors idle
    # far from linear: half the signal gives ~31 % of full thrust (idle 120 of 950 rad/s)
    assert thrusts[0.5] / thrusts[1.0] == pytest.approx(((120 + 830 * 0.5) / 950) ** 2, rel=1e-6)
    assert abs(thrusts[0.5] / thrusts[1.0] - 0.5) > 0.15


def test_disarmed_the_rotors_spin_down_to_rest() -> None:
    v = load_config().vehicle
    quad = hovering(v)
    quad.set_motor_commands(None)
    run(quad, 1.0)
    assert quad.rotor_speed_rad_s == pytest.approx([0.0] * 4, abs=1e-6) and quad.motor_commands is None


def test_motor_lag_is_first_order_in_speed_with_its_up_and_down_time_constants() -> None:
    v = load_config().vehicle  # up 30 ms, down 45 ms: whole numbers of 1 ms steps
    quad = hovering(v)
    start = hover_rotor_speed_rad_s(v)
    high = v.rotor_idle_speed_rad_s + (v.rotor_max_speed_rad_s - v.rotor_idle_speed_rad_s) * 0.8
    quad.set_motor_commands([0.8] * 4)
    run(quad, v.motor_time_constant_up_s)
    assert (quad.rotor_speed_rad_s[0] - start) / (high - start) == pytest.approx(1.0 - math.exp(-1.0), abs=1e-9)
    run(quad, 1.0)
    quad.set_motor_commands([hover_signal(v)] * 4)
    run(quad, v.motor_time_constant_down_s)
    assert (high - quad.rotor_speed_rad_s[0]) / (high - start) == pytest.approx(1.0 - math.exp(-1.0), abs=1e-6)


@pytest.mark.parametrize("airframe", AIRFRAMES)
def test_each_rotor_makes_the_torque_of_its_place_and_spin(airframe: str) -> None:
    """PX4's motor order: 0 front right CCW, 1 rear left CCW, 2 front left CW, 3 rear right CW."""
    v = load_config(airframe=airframe).vehicle
    expected_signs = [(-1, +1, +1), (+1, -1, +1), (+1, +1, -1), (-1, -1, -1)]  # roll, pitch, yaw (FRD)
    for i, signs in enumerate(expected_signs):
        quad = hovering(v)
        signals = [hover_signal(v)] * 4
        signals[i] += 0.05
        quad.set_motor_commands(signals)
        run(quad, 0.002)
        thrust_i = quad.rotor_thrust_n[i] - quad.rotor_thrust_n[(i + 1) % 4]  # the extra of rotor i
        assert np.sign(quad.torque_frd_nm) == pytest.approx(signs)
        # (the rotor drag damps the yaw rate the first steps started: a 1e-4 part of the yaw moment)
        assert quad.torque_frd_nm[2] == pytest.approx(signs[2] * v.rotor_moment_ratio_m * thrust_i, rel=1e-3)
        assert quad.torque_frd_nm[0] == pytest.approx(-v.rotor_y_frd_m[i] * thrust_i, rel=1e-6)


@pytest.mark.parametrize("airframe", AIRFRAMES)
def test_rotor_drag_opposes_the_velocity_and_grows_with_rotor_speed(airframe: str) -> None:
    v = load_config(airframe=airframe).vehicle
    quad = hovering(v)
    quad.set_external((2.0, -1.0, 0.0))
    run(quad, 0.5)
    velocity = quad.velocity_ned_m_s  # the step's drag is that of the velocity it starts with
    quad.step()
    drag = quad.drag_force_ned_n
    assert velocity[0] > 0.1 and velocity[1] < -0.05
    assert drag @ velocity < 0.0 and np.linalg.norm(np.cross(drag, velocity)) < 1e-9 * np.linalg.norm(drag)
    # level and not yawing: the four rotors' in-plane drag plus the frame's
    speed = np.linalg.norm(velocity)
    rotor = -v.rotor_drag_n_per_rad_s_m_s * quad.rotor_speed_rad_s.sum() * velocity[:2]
    frame = -np.array(v.body_drag_n_per_m2_s2[:2]) * speed * velocity[:2]
    assert drag[:2] == pytest.approx(rotor + frame, rel=1e-9)
    # the same airspeed with faster rotors drags more
    fast = Quadrotor(v, position_ned_m=(0.0, 0.0, -2.0), rotor_speed_rad_s=v.rotor_max_speed_rad_s)
    fast._v = list(velocity)
    fast.set_motor_commands([1.0] * 4)
    fast.step()
    assert np.linalg.norm(fast.drag_force_ned_n[:2]) > np.linalg.norm(drag[:2]) * 1.2


def test_the_truth_log_keeps_the_hands_force_apart_from_drag() -> None:
    sim = Simulation(load_config(), Scenario.load("push_x"))
    sim.scenario_clock.origin_s = -12.0  # the push (12 s .. 14 s, ramps 0.2 s) starts now
    sim.quad._p = [0.0, 0.0, -20.0]
    sim.quad.on_ground = False
    sim.advance_to(1.0)  # disarmed, it falls
    row = dict(zip(TRUTH_COLUMNS, sim.truth_row()))
    assert (row["fx_n"], row["fy_n"], row["fz_n"]) == (1.0, 0.0, 0.0)  # the scenario's force only
    assert row["vz_m_s"] > 5.0 and row["drag_fz_n"] < -0.1  # the frame's drag brakes the fall
    assert row["drag_fx_n"] < 0.0 < row["vx_m_s"]
    assert [row[f"esc{i}"] for i in range(4)] == [0.0] * 4 and row["armed"] == 0


def test_free_fall_from_2_m_lands_at_z_0_and_never_goes_below() -> None:
    v = load_config().vehicle
    quad = Quadrotor(v, position_ned_m=(0.0, 0.0, -2.0))
    touchdown_s = None
    for _ in range(1500):
        quad.step()
        assert quad.position_ned_m[2] <= 0.0
        if touchdown_s is None and quad.on_ground:
            touchdown_s = quad.t_s
    # a little later than in vacuum: the frame's drag (up to 6 m/s)
    assert math.sqrt(2 * 2.0 / GRAVITY_M_S2) < touchdown_s < math.sqrt(2 * 2.0 / GRAVITY_M_S2) + 0.01
    assert quad.position_ned_m[2] == 0.0 and np.all(quad.velocity_ned_m_s == 0.0)
    assert quad.ground_force_ned_n == pytest.approx([0.0, 0.0, -v.mass_kg * GRAVITY_M_S2], abs=1e-9)


def test_the_landing_gear_takes_up_a_touchdown_at_3_g_at_most() -> None:
    quad = Quadrotor(load_config().vehicle, position_ned_m=(0.0, 0.0, -0.1))
    quad._v = [0.3, 0.0, 0.0]  # drifting north as it drops
    while not quad.on_ground:
        touch_speed = float(np.linalg.norm(quad.velocity_ned_m_s))
        quad.step()
    decels = []
    while np.any(quad.velocity_ned_m_s != 0.0):  # braking along its velocity, held on the floor
        v_before = quad.velocity_ned_m_s
        decels.append(float(np.linalg.norm(quad.accel_ned_m_s2)))
        assert quad.position_ned_m[2] == 0.0 and quad.on_ground
        quad.step()
        assert np.cross(v_before, quad.velocity_ned_m_s) == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)
    assert GEAR_DECEL_M_S2 == pytest.approx(3.0 * GRAVITY_M_S2)
    assert max(decels) == pytest.approx(GEAR_DECEL_M_S2, rel=1e-9)  # never harder
    assert len(decels) * quad.dt_s == pytest.approx(touch_speed / GEAR_DECEL_M_S2, abs=2 * quad.dt_s)


def test_rests_on_the_floor_at_idle_then_lifts_off() -> None:
    v = load_config().vehicle
    quad = Quadrotor(v)
    quad.set_motor_commands([0.3] * 4)
    run(quad, 2.0)
    assert quad.on_ground and quad.position_ned_m[2] == 0.0
    assert np.all(quad.rate_frd_rad_s == 0.0) and quad.attitude.magnitude() == pytest.approx(0.0, abs=1e-12)
    weight_left_n = v.mass_kg * GRAVITY_M_S2 - quad.thrust_n
    assert quad.ground_force_ned_n[2] == pytest.approx(-weight_left_n, abs=1e-6)
    quad.set_motor_commands([0.8] * 4)
    run(quad, 0.5)
    assert not quad.on_ground and quad.position_ned_m[2] < -0.1 and np.all(quad.ground_force_ned_n == 0.0)


def test_landing_tilted_levels_the_attitude_and_keeps_yaw() -> None:
    v = load_config().vehicle
    quad = Quadrotor(v, position_ned_m=(0.0, 0.0, -0.5), yaw_rad=0.7)
    quad._w = [0.5, 0.0, 0.0]  # rolls as it falls
    run(quad, 1.0)
    assert quad.on_ground
    assert quad.attitude.as_euler("ZYX") == pytest.approx((0.7, 0.0, 0.0), abs=1e-9)


def test_specific_force_is_what_an_accelerometer_reads(config: SimConfig) -> None:
    quad = hovering(config.vehicle)
    run(quad, 0.1)
    assert quad.specific_force_frd_m_s2 == pytest.approx([0.0, 0.0, -GRAVITY_M_S2], abs=1e-9)
    resting = Quadrotor(config.vehicle)
    resting.step()
    assert resting.specific_force_frd_m_s2 == pytest.approx([0.0, 0.0, -GRAVITY_M_S2], abs=1e-9)


def test_attitude_integration_matches_scipy_rotations() -> None:
    r0 = Rotation.from_euler("ZYX", [0.4, -0.2, 0.1])
    rate_frd_rad_s = np.array([0.7, -0.3, 1.1])
    r = r0.as_matrix()
    for _ in range(1000):
        r = rotate_body(r, rate_frd_rad_s, 0.001)
    expected = (r0 * Rotation.from_rotvec(rate_frd_rad_s * 1.0)).as_matrix()  # body-frame increment
    assert r == pytest.approx(expected, abs=1e-12)


def test_advance_runs_whole_fixed_steps_and_keeps_the_remainder(config: SimConfig) -> None:
    quad = Quadrotor(config.vehicle)
    assert quad.advance(0.0105) == 10
    assert quad.advance(0.0005) == 1
    assert quad.t_s == pytest.approx(0.011, abs=1e-12)


def test_a_physics_step_costs_well_under_100_us(config: SimConfig) -> None:
    quad = hovering(config.vehicle)
    quad.set_external((0.3, 0.0, 0.0))
    n = 20000
    start_s = time.perf_counter()
    run(quad, n * quad.dt_s)
    quad_step_us = (time.perf_counter() - start_s) / n * 1e6

    sim = Simulation(config, Scenario.load("fig4"), truth_sink=lambda row: None, mocap_sink=lambda frame: None)
    start_s = time.perf_counter()
    sim.advance_to(n * sim.quad.dt_s)
    sim_step_us = (time.perf_counter() - start_s) / n * 1e6
    print(f"Quadrotor.step {quad_step_us:.1f} us, Simulation.step (autopilot, scenario, truth, mocap) {sim_step_us:.1f} us")
    assert quad_step_us < 100.0
    assert sim_step_us < 100.0
