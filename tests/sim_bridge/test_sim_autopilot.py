"""PX4 commander model, driven in lockstep through Simulation (simulated time, no sockets)."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.autopilot import KILL_MAGIC, px4_custom_mode
from sim_bridge.dynamics import GRAVITY_M_S2
from sim_bridge.flight_controller import true_hover_thrust_norm
from sim_bridge.params import SimConfig, override
from sim_bridge.simulation import Simulation

OFFBOARD = 0x00060000
AUTO_LOITER = 0x03040000
AUTO_LAND = 0x06040000
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED


def fly(sim: Simulation, duration_s: float, thrust_norm: float | None = None, rates=None, stream_hz: float = 50.0) -> None:
    """Advance duration_s; with a thrust, stream body-rate setpoints at stream_hz meanwhile."""
    rates = sim.config.imu.gyro_bias_rad_s if rates is None else rates
    period_s = 1.0 / stream_hz
    end_s = sim.t_s + duration_s
    while sim.t_s < end_s - 1e-9:
        if thrust_norm is not None:
            sim.on_setpoint(thrust_norm, rates)
        sim.advance_to(min(sim.t_s + period_s, end_s))


def set_mode(sim: Simulation, main: int, sub: int = 0) -> int:
    return sim.command(mavlink.MAV_CMD_DO_SET_MODE, (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub, 0, 0, 0, 0))


def arm(sim: Simulation, value: int = 1, force: bool = False) -> int:
    return sim.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (value, KILL_MAGIC if force else 0, 0, 0, 0, 0, 0))


def climb(sim: Simulation, height_m: float, duration_s: float) -> None:
    """Stream thrust setpoints of a PD altitude loop on the true state around the true hover thrust."""
    hover = true_hover_thrust_norm(sim.config)
    end_s = sim.t_s + duration_s
    while sim.t_s < end_s - 1e-9:
        error_m, vz = sim.quad._p[2] + height_m, sim.quad._v[2]
        thrust = hover * (1.0 + (4.0 * error_m + 3.0 * vz) / GRAVITY_M_S2)
        sim.on_setpoint(min(max(thrust, 0.0), 1.0), sim.config.imu.gyro_bias_rad_s)
        sim.advance_to(min(sim.t_s + 0.02, end_s))


def airborne(config: SimConfig) -> Simulation:
    """Armed in OFFBOARD, climbed to about 1 m and nearly at rest, setpoints still streaming."""
    sim = Simulation(config)
    fly(sim, 1.2, 0.0)
    assert set_mode(sim, 6) == ACCEPTED and arm(sim) == ACCEPTED
    climb(sim, 1.0, 3.0)
    assert -1.1 < sim.quad.position_ned_m[2] < -0.9 and abs(sim.quad.velocity_ned_m_s[2]) < 0.05
    return sim


def test_custom_mode_encoding_matches_px4() -> None:
    assert px4_custom_mode(6) == OFFBOARD
    assert px4_custom_mode(4, 3) == AUTO_LOITER
    assert px4_custom_mode(4, 6) == AUTO_LAND


def test_boots_disarmed_in_auto_loiter_on_the_ground(config: SimConfig) -> None:
    sim = Simulation(config)
    fly(sim, 0.1)
    ap = sim.autopilot
    assert (ap.custom_mode, ap.armed, ap.system_status) == (AUTO_LOITER, False, mavlink.MAV_STATE_STANDBY)
    assert ap.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND


def test_offboard_needs_a_stream_faster_than_2_hz_for_1_s(config: SimConfig) -> None:
    sim = Simulation(config)
    assert set_mode(sim, 6) == REJECTED
    fly(sim, 0.8, 0.0)
    assert set_mode(sim, 6) == REJECTED  # streaming, but not yet for 1 s
    fly(sim, 3.0, 0.0, stream_hz=1.5)  # too slow: each gap restarts the stream
    assert set_mode(sim, 6) == REJECTED
    fly(sim, 1.2, 0.0)
    assert set_mode(sim, 6) == ACCEPTED
    assert sim.autopilot.custom_mode == OFFBOARD


def test_arming_in_offboard_needs_the_stream_and_arming_in_loiter_idles_on_the_ground(config: SimConfig) -> None:
    sim = Simulation(config)
    fly(sim, 1.2, 0.0)
    assert set_mode(sim, 6) == ACCEPTED
    fly(sim, 0.8)  # the stream stops while disarmed
    assert arm(sim) == REJECTED
    assert set_mode(sim, 4, 3) == ACCEPTED and arm(sim) == ACCEPTED
    fly(sim, 3.0)
    assert sim.autopilot.armed and sim.quad.on_ground
    assert sim.vehicle.thrust_norm == config.autopilot.idle_thrust_norm
    assert sim.autopilot.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND


def test_disarm_refused_in_the_air_and_kill_drops_it(config: SimConfig) -> None:
    sim = airborne(config)
    assert arm(sim, 0) == REJECTED  # PX4 answers TEMPORARILY_REJECTED, not DENIED
    assert sim.autopilot.armed
    assert arm(sim, 0, force=True) == ACCEPTED
    assert not sim.autopilot.armed
    fly(sim, 1.5, 0.6)  # setpoints are ignored once disarmed: it falls
    assert sim.quad.on_ground and sim.quad.position_ned_m[2] == 0.0


def test_lost_stream_lands_after_com_of_loss_t_then_disarms(config: SimConfig) -> None:
    sim = airborne(config)
    sim.on_setpoint(true_hover_thrust_norm(config), config.imu.gyro_bias_rad_s)  # the last one
    stop_s = sim.t_s
    while sim.autopilot.custom_mode == OFFBOARD:
        fly(sim, 0.004)
    assert sim.t_s - stop_s == pytest.approx(config.px4.COM_OF_LOSS_T, abs=0.01)
    assert sim.autopilot.custom_mode == AUTO_LAND
    assert sim.autopilot.system_status == mavlink.MAV_STATE_CRITICAL
    fly(sim, 0.5)
    assert sim.autopilot.landed_state == mavlink.MAV_LANDED_STATE_LANDING
    xy_start = sim.quad.position_ned_m[:2]
    while sim.autopilot.landed_state != mavlink.MAV_LANDED_STATE_ON_GROUND:
        fly(sim, 0.01)
        assert sim.t_s - stop_s < 8.0
    landed_s = sim.t_s
    assert np.linalg.norm(sim.quad.position_ned_m[:2] - xy_start) < 0.1  # straight down
    while sim.autopilot.armed:
        fly(sim, 0.01)
        assert sim.t_s - landed_s < 5.0
    assert sim.t_s - landed_s == pytest.approx(config.px4.COM_DISARM_LAND, abs=0.02)
    assert sim.autopilot.system_status == mavlink.MAV_STATE_STANDBY


def test_hold_failsafe_keeps_position_and_a_mode_switch_ends_it(config: SimConfig) -> None:
    sim = airborne(override(config, "px4", "COM_OBL_RC_ACT", 5))
    fly(sim, 1.1)
    assert sim.autopilot.custom_mode == AUTO_LOITER and sim.autopilot.in_failsafe
    fly(sim, 1.0)
    held_m = sim.quad.position_ned_m
    fly(sim, 5.0)
    assert np.linalg.norm(sim.quad.position_ned_m - held_m) < 0.05
    assert np.linalg.norm(sim.quad.velocity_ned_m_s) < 0.05
    assert sim.command(mavlink.MAV_CMD_NAV_LAND, (0,) * 7) == ACCEPTED
    assert sim.autopilot.custom_mode == AUTO_LAND and sim.autopilot.system_status == mavlink.MAV_STATE_ACTIVE


def test_offboard_landing_is_detected_and_auto_disarms(config: SimConfig) -> None:
    sim = airborne(config)
    fly(sim, 3.0, true_hover_thrust_norm(config) - 0.03)  # a slow descent onto the floor
    assert sim.quad.on_ground and sim.autopilot.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR  # thrust too high
    fly(sim, 1.0, 0.0)
    assert sim.autopilot.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    fly(sim, config.px4.COM_DISARM_LAND + 0.1, 0.0)
    assert not sim.autopilot.armed


def test_unknown_modes_and_commands(config: SimConfig) -> None:
    sim = Simulation(config)
    assert set_mode(sim, 2) == REJECTED  # ALTCTL: not modelled
    assert set_mode(sim, 4, 4) == REJECTED  # AUTO.MISSION: not modelled
    assert sim.command(mavlink.MAV_CMD_DO_SET_SERVO, (0,) * 7) is None  # not the commander's
