"""The airframe profiles: none is the ground station's estimator model, each is what it says it is."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from sim_bridge import airframes
from sim_bridge.dynamics import GRAVITY_M_S2, hover_rotor_speed_rad_s
from sim_bridge.flight_controller import Multicopter, true_hover_thrust_norm
from sim_bridge.params import load_config

REPO = Path(__file__).resolve().parents[2]
with open(REPO / "config" / "default.toml", "rb") as f:
    GROUND_STATION_MODEL = tomllib.load(f)["vehicle"]  # what the ground station's estimator assumes
AIRFRAMES = ("quad", "small", "heavy", "iris")
PX4_DEFAULT_GAINS = {"MC_ROLLRATE_P": 0.15, "MC_ROLLRATE_I": 0.2, "MC_ROLLRATE_D": 0.003, "MC_PITCHRATE_P": 0.15,
                     "MC_PITCHRATE_I": 0.2, "MC_PITCHRATE_D": 0.003, "MC_YAWRATE_P": 0.2, "MC_YAWRATE_I": 0.1}  # fmt: skip


def test_the_shipped_profiles_and_the_default() -> None:
    assert airframes.names() == sorted(AIRFRAMES)
    assert load_config().vehicle.airframe == airframes.DEFAULT_AIRFRAME == "quad"


@pytest.mark.parametrize("name", AIRFRAMES)
def test_no_profile_is_the_ground_station_model(name: str) -> None:
    c = load_config(airframe=name)
    v = c.vehicle
    gs = GROUND_STATION_MODEL
    assert v.mass_kg != gs["mass_kg"] and tuple(v.inertia_kg_m2) != tuple(gs["inertia_kg_m2"])
    assert gs["motor_time_constant_s"] not in (v.motor_time_constant_up_s, v.motor_time_constant_down_s)
    assert v.rotor_idle_speed_rad_s > 0.0  # thrust ~ (idle + span x signal)^2: not linear in the signal
    assert v.rotor_drag_n_per_rad_s_m_s > 0.0  # it has drag
    assert abs(true_hover_thrust_norm(c) - c.px4.MPC_THR_HOVER) > 0.03  # its firmware's belief is off
    assert abs(true_hover_thrust_norm(c) - gs["hover_thrust"]) > 0.03


@pytest.mark.parametrize("name", AIRFRAMES)
def test_its_rate_response_is_not_the_ground_stations_first_order_loop(name: str) -> None:
    """The ground station models the onboard loop of every axis as T1 T2 w'' + T2 w' + w = w_cmd;
    the PX4 PID on this airframe responds otherwise on some axis (yaw has far less authority)."""
    c = load_config(airframe=name)
    t1, t2 = GROUND_STATION_MODEL["motor_time_constant_s"], GROUND_STATION_MODEL["rate_time_constant_s"][0]
    _, model = signal.step(signal.lti([1.0], [t1 * t2, t2, 1.0]), T=np.arange(1, 501) * 1e-3)
    bias = np.array(c.imu.gyro_bias_rad_s)
    worst = 0.0
    for axis in (0, 2):
        vehicle = Multicopter(c, position_ned_m=(0.0, 0.0, -5.0), rotor_speed_rad_s=hover_rotor_speed_rad_s(c.vehicle))
        step = np.zeros(3)
        step[axis] = 1.0
        vehicle.set_setpoint(true_hover_thrust_norm(c), bias + step)
        response = []
        for _ in range(500):
            vehicle.step()
            response.append(vehicle.quad._w[axis])
        worst = max(worst, float(np.abs(np.array(response) - model).max()))
    assert worst > 0.2


def test_quad_is_a_px4_like_1_kg_quad_with_px4s_defaults_in_its_firmware() -> None:
    c = load_config(airframe="quad")
    assert 1.0 < c.vehicle.mass_kg < 1.2 and 0.9 < c.vehicle.thrust_efficiency < 1.0
    assert c.px4.THR_MDL_FAC == 0.0 and c.px4.MPC_THR_HOVER == 0.5  # the common, wrong case
    assert {k: getattr(c.px4, k) for k in PX4_DEFAULT_GAINS} == PX4_DEFAULT_GAINS
    assert abs(c.px4.CA_ROTOR0_KM) != c.vehicle.rotor_moment_ratio_m  # PX4's 0.05, not its props' KM


def test_small_tilts_less_than_30_deg_against_a_1_n_push_and_has_faster_motors() -> None:
    small, quad = load_config(airframe="small"), load_config(airframe="quad")
    assert 0.1 < small.vehicle.mass_kg < 0.4
    assert math.degrees(math.atan(1.0 / (small.vehicle.mass_kg * GRAVITY_M_S2))) < 30.0
    assert small.vehicle.motor_time_constant_up_s < quad.vehicle.motor_time_constant_up_s
    assert small.px4.MC_ROLLRATE_P != quad.px4.MC_ROLLRATE_P  # its own gains


def test_heavy_is_about_2_kg_with_slower_motors() -> None:
    heavy, quad = load_config(airframe="heavy"), load_config(airframe="quad")
    assert 1.8 < heavy.vehicle.mass_kg < 2.2
    assert heavy.vehicle.motor_time_constant_up_s > quad.vehicle.motor_time_constant_up_s
    assert heavy.vehicle.motor_time_constant_down_s > quad.vehicle.motor_time_constant_down_s


def test_iris_is_gazebo_classics_iris_flown_by_px4_airframe_10016() -> None:
    c = load_config(airframe="iris")
    v, px4 = c.vehicle, c.px4
    assert (v.mass_kg, v.inertia_kg_m2) == (1.5, (0.029125, 0.029125, 0.055225))
    assert v.rotor_max_thrust_n == pytest.approx(5.84e-06 * 1100.0**2, rel=1e-6)
    assert (v.rotor_max_speed_rad_s, v.motor_time_constant_up_s, v.motor_time_constant_down_s) == (1100.0, 0.0125, 0.025)
    assert (v.rotor_moment_ratio_m, px4.CA_ROTOR0_KM, v.rotor_drag_n_per_rad_s_m_s) == (0.06, 0.05, 8.06428e-05)
    assert [(px4.CA_ROTOR0_PX, px4.CA_ROTOR0_PY), (px4.CA_ROTOR1_PX, px4.CA_ROTOR1_PY),
            (px4.CA_ROTOR2_PX, px4.CA_ROTOR2_PY), (px4.CA_ROTOR3_PX, px4.CA_ROTOR3_PY)] == [
        (0.1515, 0.245), (-0.1515, -0.1875), (0.1515, -0.245), (-0.1515, 0.1875)]  # fmt: skip


@pytest.mark.parametrize("name", AIRFRAMES)
def test_the_firmware_knows_where_the_rotors_are_and_which_way_they_spin(name: str) -> None:
    c = load_config(airframe=name)
    v, px4 = c.vehicle, c.px4
    for i in range(4):
        assert (getattr(px4, f"CA_ROTOR{i}_PX"), getattr(px4, f"CA_ROTOR{i}_PY")) == (v.rotor_x_frd_m[i], v.rotor_y_frd_m[i])
        assert math.copysign(1.0, getattr(px4, f"CA_ROTOR{i}_KM")) == v.rotor_direction[i]  # KM > 0: CCW
