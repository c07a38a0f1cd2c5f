"""Rigid-body physics (world NED, body FRD): hover, floor contact, rate loop, motor lag, forces."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from scipy import signal
from scipy.spatial.transform import Rotation

from sim_bridge.dynamics import GRAVITY_M_S2, Quadrotor, rotate_body, thrust_n_from_norm, true_hover_thrust_norm
from sim_bridge.params import SimConfig, VehicleParams, override
from sim_bridge.scenario import Scenario
from sim_bridge.simulation import Simulation


def hovering(params: VehicleParams, altitude_m: float = 2.0) -> Quadrotor:
    """In the air at rest, thrust settled at m g, rates commanded = gyro bias so the true rates are 0."""
    quad = Quadrotor(params, position_ned_m=(0.0, 0.0, -altitude_m), thrust_n=params.mass_kg * GRAVITY_M_S2)
    quad.set_command(true_hover_thrust_norm(params), params.gyro_bias_rad_s)
    return quad


def run(quad: Quadrotor, duration_s: float) -> None:
    for _ in range(round(duration_s / quad.dt_s)):
        quad.step()


def test_true_hover_thrust_differs_from_the_believed_one(config: SimConfig) -> None:
    v = config.vehicle
    u = true_hover_thrust_norm(v)
    assert u == pytest.approx(9.80665 / (0.97 * 20.0), abs=1e-12)  # 0.5055, not MPC_THR_HOVER = 0.5
    assert thrust_n_from_norm(v, u) == pytest.approx(v.mass_kg * GRAVITY_M_S2, abs=1e-12)
    quadratic = override(config, "vehicle", "thrust_model_factor", 0.3).vehicle
    assert thrust_n_from_norm(quadratic, true_hover_thrust_norm(quadratic)) == pytest.approx(9.80665, abs=1e-9)


def test_hover_at_true_hover_thrust_holds_altitude_within_1_cm_for_5_s(config: SimConfig) -> None:
    quad = hovering(config.vehicle)
    worst_m = 0.0
    for _ in range(5000):
        quad.step()
        worst_m = max(worst_m, float(np.max(np.abs(quad.position_ned_m - [0.0, 0.0, -2.0]))))
    assert worst_m < 0.01
    assert np.allclose(quad.rate_frd_rad_s, 0.0, atol=1e-9)


def test_free_fall_from_2_m_lands_at_z_0_and_never_goes_below(config: SimConfig) -> None:
    quad = Quadrotor(config.vehicle, position_ned_m=(0.0, 0.0, -2.0))
    quad.set_command(0.0, None)
    touchdown_s = None
    for _ in range(1500):
        quad.step()
        assert quad.position_ned_m[2] <= 0.0
        if touchdown_s is None and quad.on_ground:
            touchdown_s = quad.t_s
    assert touchdown_s == pytest.approx(math.sqrt(2 * 2.0 / GRAVITY_M_S2), abs=0.002)  # 0.639 s
    assert quad.position_ned_m[2] == 0.0
    assert np.all(quad.velocity_ned_m_s == 0.0)
    # Resting: the floor carries the weight (its force points up, -z in NED).
    assert quad.ground_force_ned_n == pytest.approx([0.0, 0.0, -GRAVITY_M_S2], abs=1e-9)


def test_rests_on_the_floor_at_low_thrust_then_lifts_off(config: SimConfig) -> None:
    v = config.vehicle
    quad = Quadrotor(v)
    quad.set_command(0.3, (0.2, 0.0, 0.0))
    run(quad, 2.0)
    assert quad.on_ground and quad.position_ned_m[2] == 0.0
    assert np.all(quad.rate_frd_rad_s == 0.0)
    assert quad.attitude.magnitude() == pytest.approx(0.0, abs=1e-12)
    weight_left_n = v.mass_kg * GRAVITY_M_S2 - thrust_n_from_norm(v, 0.3)
    assert quad.ground_force_ned_n[2] == pytest.approx(-weight_left_n, abs=1e-6)  # -3.99 N
    quad.set_command(0.65, v.gyro_bias_rad_s)
    run(quad, 0.5)
    assert not quad.on_ground and quad.position_ned_m[2] < -0.1
    assert np.all(quad.ground_force_ned_n == 0.0)


def test_landing_tilted_levels_the_attitude_and_keeps_yaw(config: SimConfig) -> None:
    v = config.vehicle
    quad = Quadrotor(v, position_ned_m=(0.0, 0.0, -0.5), yaw_rad=0.7)
    quad.set_command(0.0, (0.5, v.gyro_bias_rad_s[1], v.gyro_bias_rad_s[2]))  # rolls as it falls
    run(quad, 1.0)
    assert quad.on_ground
    yaw, pitch, roll = quad.attitude.as_euler("ZYX")
    assert (yaw, pitch, roll) == pytest.approx((0.7, 0.0, 0.0), abs=1e-9)


def test_rate_step_reaches_63_percent_near_t2_plus_t1_and_settles_at_command_minus_bias(config: SimConfig) -> None:
    v = config.vehicle
    quad = hovering(v)
    step_rad_s = 1.0
    bias_x = v.gyro_bias_rad_s[0]
    quad.set_command(true_hover_thrust_norm(v), (step_rad_s, v.gyro_bias_rad_s[1], v.gyro_bias_rad_s[2]))
    times_s, roll_rate = [], []
    for _ in range(1000):
        quad.step()
        times_s.append(quad.t_s)
        roll_rate.append(quad.rate_frd_rad_s[0])
    final_rad_s = step_rad_s - bias_x  # the loop tracks the biased gyro: w = w_cmd - bias
    assert roll_rate[-1] == pytest.approx(final_rad_s, abs=1e-4)
    t63_s = next(t for t, w in zip(times_s, roll_rate) if w >= 0.632 * final_rad_s)
    # Eqs. 5-7: T1 T2 w'' + T2 w' + w = w_cmd - bias.
    t1, t2 = v.motor_time_constant_s, v.rate_time_constant_s
    model_t = np.linspace(0.0, 0.5, 50001)
    _, model_w = signal.step(signal.lti([1.0], [t1 * t2, t2, 1.0]), T=model_t)
    model_t63_s = model_t[np.argmax(model_w >= 0.632)]
    assert t63_s == pytest.approx(model_t63_s, abs=0.002)
    assert t2 <= t63_s <= t1 + t2 + 0.005


def test_thrust_follows_its_command_with_the_motor_lag(config: SimConfig) -> None:
    v = config.vehicle
    quad = hovering(v)
    start_n = quad.thrust_n
    target_n = thrust_n_from_norm(v, true_hover_thrust_norm(v) + 0.1)
    quad.set_command(true_hover_thrust_norm(v) + 0.1, v.gyro_bias_rad_s)
    run(quad, v.motor_time_constant_s)
    fraction = (quad.thrust_n - start_n) / (target_n - start_n)
    assert fraction == pytest.approx(1.0 - math.exp(-1.0), abs=1e-9)  # 63.2 % at T1 = 20 ms
    run(quad, 10 * v.motor_time_constant_s)
    assert quad.thrust_n == pytest.approx(target_n, rel=1e-4)


def test_scenario_force_of_1_n_on_1_kg_gives_1_m_s2(config: SimConfig) -> None:
    quad = hovering(config.vehicle)
    force_n, torque_nm = Scenario.load("push_x").force_at(9.0)  # inside the push, after its ramp
    quad.set_external(force_n, torque_nm)
    run(quad, 0.5)
    assert quad.accel_ned_m_s2 == pytest.approx([1.0, 0.0, 0.0], abs=1e-9)
    assert quad.velocity_ned_m_s[0] == pytest.approx(0.5, abs=1e-9)


def test_frames_roll_right_moves_east_pitch_up_moves_back(config: SimConfig) -> None:
    v = config.vehicle
    bx, by, bz = v.gyro_bias_rad_s
    for rates, axis, sign in (((bx + 0.5, by, bz), 1, +1.0), ((bx, by + 0.5, bz), 0, -1.0)):
        quad = hovering(v)
        quad.set_command(true_hover_thrust_norm(v), rates)
        run(quad, 0.3)
        assert sign * quad.velocity_ned_m_s[axis] > 0.01
        # Thrust tilts with body -z: the specific force stays along body -z.
        f_frd = quad.specific_force_frd_m_s2
        assert abs(f_frd[0]) < 1e-6 and abs(f_frd[1]) < 1e-6 and f_frd[2] < 0.0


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
