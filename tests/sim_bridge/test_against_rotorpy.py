"""Our rotor-level rigid body (sim_bridge.dynamics) against rotorpy's Multirotor, the field's model.

Both get one airframe profile's parameters and the same rotor-speed commands from the same state.
rotorpy integrates its ODE tightly (DOP853, rtol 1e-10) and is the reference; ours runs its fixed
1 ms steps. Two kinds of check:
- the model: at every sampled state of rotorpy's flights, our step's angular acceleration, torque,
  drag force and acceleration equal rotorpy's `statedot` / `compute_body_wrench` to rounding;
- the integration: our flights stay within the first-order error of a 1 ms semi-implicit Euler step
  of rotorpy's, and that error is all discretisation: 4x the step rate leaves a quarter of it.
Frames: ours world NED / body FRD; rotorpy's world z up (ENU, as its PX4 bridge takes it) / body
FLU; every conversion goes through `Frames`. Where the models differ by design, the feature is set
equal or off on both sides (see `compared_params`, `rotorpy_params`, `rotorpy_vehicle`).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pytest
from rotorpy.vehicles.multirotor import Multirotor
from scipy.spatial.transform import Rotation

from sim_bridge.dynamics import GRAVITY_M_S2, Quadrotor, hover_rotor_speed_rad_s, hover_signal
from sim_bridge.params import VehicleParams, load_config

AIRFRAMES = ("quad", "small", "heavy", "iris")
SCENARIOS = ("hover", "one_motor_step", "tilt_translating", "yaw_torque")
FLIGHT_S = 1.0
SAMPLE_S = 0.1  # rotorpy's step (constant commands within): the states we compare at
START_NED_M = (0.0, 0.0, -10.0)  # high above the floor: neither model's ground contact takes part
# rotorpy's own default (RK45, rtol 1e-3) would be off by more than our 1 ms step: it is the reference here.
ROTORPY_INTEGRATOR = {"method": "DOP853", "rtol": 1e-10, "atol": 1e-10}


class Frames:
    """NED <-> ENU for world vectors, FRD <-> FLU for body vectors. Both maps are proper rotations and
    their own inverses, so each function converts either way."""

    WORLD = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    BODY = np.diag([1.0, -1.0, -1.0])

    @classmethod
    def world(cls, v: np.ndarray) -> np.ndarray:
        return cls.WORLD @ v

    @classmethod
    def body(cls, v: np.ndarray) -> np.ndarray:
        return cls.BODY @ v

    @classmethod
    def attitude(cls, r: np.ndarray) -> np.ndarray:
        """R body -> world: FRD -> NED to FLU -> ENU, or back."""
        return cls.WORLD @ r @ cls.BODY


@functools.cache
def compared_params(airframe: str) -> VehicleParams:
    # Ours spins up and down with two time constants, rotorpy with one: both get the spin-up one.
    v = load_config(airframe=airframe).vehicle
    return dataclasses.replace(v, motor_time_constant_down_s=v.motor_time_constant_up_s)


def rotorpy_params(v: VehicleParams) -> dict:
    """Our profile in rotorpy's terms, from the profile's own fields (not through our dynamics code)."""
    k_eta = v.thrust_efficiency * v.rotor_max_thrust_n / v.rotor_max_speed_rad_s**2  # efficiency folded in
    rotors_frd_m = zip(v.rotor_x_frd_m, v.rotor_y_frd_m)
    return {
        "mass": v.mass_kg,
        "Ixx": v.inertia_kg_m2[0], "Iyy": v.inertia_kg_m2[1], "Izz": v.inertia_kg_m2[2],
        "Ixy": 0.0, "Ixz": 0.0, "Iyz": 0.0,
        "num_rotors": 4,
        # our rotors lie in the body's x-y plane through the centre of mass
        "rotor_pos": {f"r{i + 1}": Frames.body(np.array([x, y, 0.0])) for i, (x, y) in enumerate(rotors_frd_m)},
        # rotorpy's sign is its yaw moment's about FLU z; ours (+1 CCW from above) yaws the body about FRD +z
        "rotor_directions": -np.array(v.rotor_direction),
        "c_Dx": v.body_drag_n_per_m2_s2[0], "c_Dy": v.body_drag_n_per_m2_s2[1], "c_Dz": v.body_drag_n_per_m2_s2[2],
        "k_eta": k_eta,
        "k_m": v.rotor_moment_ratio_m * k_eta,
        "k_d": v.rotor_drag_n_per_rad_s_m_s,
        # not in our model, so off in rotorpy's: drag along the rotor axis (induced inflow), translational
        # lift, blade flapping moments, motor noise
        "k_z": 0.0, "k_h": 0.0, "k_flap": 0.0, "motor_noise_std": 0.0,
        "tau_m": v.motor_time_constant_up_s,
        # an armed ESC never commands below idle; the ESC signal -> speed map is ours alone, rotorpy is
        # handed the steady speeds it gives
        "rotor_speed_min": v.rotor_idle_speed_rad_s, "rotor_speed_max": v.rotor_max_speed_rad_s,
    }  # fmt: skip


def rotorpy_vehicle(v: VehicleParams) -> Multirotor:
    vehicle = Multirotor(rotorpy_params(v), integrator_kwargs=ROTORPY_INTEGRATOR)  # aero on, ground off
    # rotorpy's g is 9.81, ours standard gravity: a constant, not physics (it would show as 3.4e-3 m/s^2
    # at hover). Its weight is computed in __init__, so both are set.
    vehicle.g = GRAVITY_M_S2
    vehicle.weight = np.array([0.0, 0.0, -v.mass_kg * GRAVITY_M_S2])
    return vehicle


def scenario_start(v: VehicleParams, scenario: str) -> tuple[list[float], np.ndarray, np.ndarray]:
    """ESC signals, the attitude (FRD -> NED) and the velocity (NED, m/s) a flight starts with, at hover
    rotor speed and zero body rates."""
    s = hover_signal(v)
    r_frd_to_ned, velocity_ned_m_s = np.eye(3), np.zeros(3)
    signals = [s] * 4
    if scenario == "one_motor_step":  # rotor 0 (front right) steps up: rolls, pitches and yaws it
        signals[0] = s + 0.05
    elif scenario == "tilt_translating":  # 10 deg of roll held (equal rotors) at 3 m/s: rotor and frame drag
        r_frd_to_ned = Rotation.from_euler("ZYX", [0.3, 0.0, math.radians(10.0)]).as_matrix()
        velocity_ned_m_s = np.array([3.0, -1.0, 0.0])
    elif scenario == "yaw_torque":  # CCW pair up, CW pair down, while translating: the rotor drag's yaw moment
        signals = [s + 0.03, s + 0.03, s - 0.03, s - 0.03]
        velocity_ned_m_s = np.array([2.0, 1.0, 0.0])
    return signals, r_frd_to_ned, velocity_ned_m_s


def steady_speeds_rad_s(v: VehicleParams, signals: list[float]) -> np.ndarray:
    return v.rotor_idle_speed_rad_s + (v.rotor_max_speed_rad_s - v.rotor_idle_speed_rad_s) * np.array(signals)


def ours_at(v: VehicleParams, state: dict, signals: list[float] | None = None) -> Quadrotor:
    """Our vehicle in a rotorpy state; with no signals, ones holding its rotor speeds steady."""
    quad = Quadrotor(v, position_ned_m=Frames.world(state["x"]))
    quad._v = list(Frames.world(state["v"]))
    quad._r = list(Frames.attitude(Rotation.from_quat(state["q"]).as_matrix()).ravel())
    quad._w = list(Frames.body(state["w"]))
    quad._rotor = list(state["rotor_speeds"])
    span = v.rotor_max_speed_rad_s - v.rotor_idle_speed_rad_s
    quad.set_motor_commands(signals or list((state["rotor_speeds"] - v.rotor_idle_speed_rad_s) / span))
    return quad


def rotorpy_start(v: VehicleParams, scenario: str) -> dict:
    _, r_frd_to_ned, velocity_ned_m_s = scenario_start(v, scenario)
    return {
        "x": Frames.world(np.array(START_NED_M)),
        "v": Frames.world(velocity_ned_m_s),
        "q": Rotation.from_matrix(Frames.attitude(r_frd_to_ned)).as_quat(),  # (x, y, z, w), body -> world
        "w": np.zeros(3),
        "wind": np.zeros(3),
        "rotor_speeds": np.full(4, hover_rotor_speed_rad_s(v)),
    }


@functools.cache
def rotorpy_flight(airframe: str, scenario: str) -> tuple[dict, ...]:
    """rotorpy's states every SAMPLE_S from the start, its commands constant."""
    v = compared_params(airframe)
    vehicle = rotorpy_vehicle(v)
    control = {"cmd_motor_speeds": steady_speeds_rad_s(v, scenario_start(v, scenario)[0])}
    states = [rotorpy_start(v, scenario)]
    for _ in range(round(FLIGHT_S / SAMPLE_S)):
        states.append(vehicle.step({k: np.copy(a) for k, a in states[-1].items()}, control, SAMPLE_S))
    return tuple(states)


def test_rotorpy_world_is_z_up_and_its_body_flu() -> None:
    """What `Frames` assumes: gravity along world -z, thrust along body +z, a positive roll about FLU x
    (right side down) pushes toward world -y (ENU's south)."""
    v = compared_params("quad")
    vehicle = rotorpy_vehicle(v)
    state = rotorpy_start(v, "hover")
    climb = {"cmd_motor_speeds": state["rotor_speeds"]}
    state["rotor_speeds"] = state["rotor_speeds"] * 1.1
    assert vehicle.statedot(state, climb, 0.0)["vdot"] == pytest.approx([0.0, 0.0, 0.21 * GRAVITY_M_S2], rel=1e-9)
    state["q"] = Rotation.from_euler("x", 0.1).as_quat()
    assert vehicle.statedot(state, climb, 0.0)["vdot"][1] < 0.0
    left_rotors = [i for i, y in enumerate(v.rotor_y_frd_m) if y < 0.0]  # FRD y < 0 is FLU y > 0
    state["rotor_speeds"][left_rotors] += 10.0
    assert vehicle.statedot(state, climb, 0.0)["wdot"][0] > 0.0  # the left side up: a roll about +x FLU


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("airframe", AIRFRAMES)
def test_forces_and_torques_equal_rotorpys_at_every_state_of_its_flight(airframe: str, scenario: str) -> None:
    v = compared_params(airframe)
    vehicle = rotorpy_vehicle(v)
    for state in rotorpy_flight(airframe, scenario):
        steady = {"cmd_motor_speeds": state["rotor_speeds"]}  # so our step's rotor lag moves nothing
        expected = vehicle.statedot(state, steady, 0.0)
        r_flu_to_enu = Rotation.from_quat(state["q"]).as_matrix()
        airspeed_flu_m_s = r_flu_to_enu.T @ state["v"]  # no wind
        force_flu_n, torque_flu_nm = vehicle.compute_body_wrench(state["w"], state["rotor_speeds"], airspeed_flu_m_s)
        drag_flu_n = force_flu_n - [0.0, 0.0, vehicle.k_eta * np.sum(state["rotor_speeds"] ** 2)]
        quad = ours_at(v, state)
        rate_before_frd_rad_s, r_before = quad.rate_frd_rad_s, quad.r_frd_to_ned
        quad.step()
        angular_accel_frd_rad_s2 = (quad.rate_frd_rad_s - rate_before_frd_rad_s) / quad.dt_s
        # 1e-9: rounding (measured: 1.3e-12 rad/s^2 of up to 42, from a rate change over 1 ms; 4e-15 N
        # of drag, 2e-16 N m of torque, 4e-15 m/s^2); a 2 % error in any coefficient fails it.
        assert angular_accel_frd_rad_s2 == pytest.approx(Frames.body(expected["wdot"]), rel=1e-9, abs=1e-9)
        assert quad.torque_frd_nm == pytest.approx(Frames.body(torque_flu_nm), rel=1e-9, abs=1e-12)
        assert quad.drag_force_ned_n == pytest.approx(Frames.world(r_flu_to_enu @ drag_flu_n), rel=1e-9, abs=1e-12)
        # Semi-implicit Euler: our step applies the thrust in the attitude it ends with, so the step's
        # acceleration is the continuous one plus thrust x (the turn of body z within the step).
        lead_ned_m_s2 = -quad.thrust_n / v.mass_kg * (quad.r_frd_to_ned - r_before)[:, 2]
        assert quad.accel_ned_m_s2 - lead_ned_m_s2 == pytest.approx(Frames.world(expected["vdot"]), abs=1e-9)


# Our flights' largest distance from rotorpy's at 1 kHz (position m, attitude deg): about 1.5x the
# largest of the four profiles', which the refinement check below shows is the first-order error of the
# 1 ms step (semi-implicit Euler: rates, attitude and velocity are each updated before the next uses
# them), not a difference of the models. Hover is an exact equilibrium of both, and a held tilt turns
# neither: rounding only.
FLIGHT_TOLERANCE = {
    "hover": (1e-12, 1e-12),
    "one_motor_step": (0.025, 3.0),  # it flips past 110-160 deg in the second; small turns fastest
    "tilt_translating": (2e-3, 1e-12),
    "yaw_torque": (5e-3, 0.5),  # iris' uneven arms make its yaw pair roll it too (43 deg in the second)
}
ROUNDING = 1e-9  # below this a difference is rounding: no ratio to check
ROTOR_SPEED_TOLERANCE_RAD_S = 1e-6  # both lags are exact for constant commands; rotorpy's rtol 1e-10 of ~1000 rad/s


def flight_differences(airframe: str, scenario: str, physics_rate_hz: float) -> np.ndarray:
    """Our flight against rotorpy's: the largest position (m), attitude (deg) and rotor speed (rad/s)
    differences at its samples."""
    v = dataclasses.replace(compared_params(airframe), physics_rate_hz=physics_rate_hz)
    states = rotorpy_flight(airframe, scenario)
    quad = ours_at(v, states[0], scenario_start(v, scenario)[0])
    differences = []
    for state in states[1:]:
        quad.advance(SAMPLE_S)
        attitude = Rotation.from_matrix(Frames.attitude(Rotation.from_quat(state["q"]).as_matrix()))
        differences.append((
            np.linalg.norm(quad.position_ned_m - Frames.world(state["x"])),
            math.degrees((attitude.inv() * quad.attitude).magnitude()),
            np.max(np.abs(quad.rotor_speed_rad_s - state["rotor_speeds"])),
        ))  # fmt: skip
    return np.max(differences, axis=0)


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("airframe", AIRFRAMES)
def test_flights_agree_to_the_first_order_error_of_our_1_ms_step(airframe: str, scenario: str) -> None:
    position_m, attitude_deg, rotor_rad_s = flight_differences(airframe, scenario, 1000.0)
    fine = flight_differences(airframe, scenario, 4000.0)
    assert position_m <= FLIGHT_TOLERANCE[scenario][0] and attitude_deg <= FLIGHT_TOLERANCE[scenario][1]
    assert rotor_rad_s <= ROTOR_SPEED_TOLERANCE_RAD_S and fine[2] <= ROTOR_SPEED_TOLERANCE_RAD_S
    # A step 4x shorter leaves a quarter of the difference: all of it is our step's first-order error,
    # and the two models' continuous flights are the same (a model difference would not shrink).
    for coarse_value, fine_value in zip((position_m, attitude_deg), fine[:2]):
        if coarse_value > ROUNDING:
            assert fine_value / coarse_value == pytest.approx(0.25, abs=0.02)
        else:
            assert fine_value <= ROUNDING
