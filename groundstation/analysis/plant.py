"""The 1-D near-hover plants of Section III-A, with the parameters the flight code uses.

Axis 'x' is the paper's model (4)-(9): translation along world x (north) and rotation about the pitch
axis, s = (x, ẋ, θ, θ̇, τ), u = θ̇_cmd, y = (x, θ). θ is the tilt that accelerates +x (ẍ = gθ); in
body FRD that is minus the pitch angle, so θ̇_cmd is minus the commanded FRD pitch rate. The sign
flip is a similarity transform: it changes no eigenvalue.

Axis 'z' is the analogous vertical model, which the paper does not write down. The thrust has no
attitude stage: the ground station commands the mass-normalized collective thrust c directly and
the motors follow it as a first-order lag T1, eq. (6) applied to thrust. About hover (c = g) and in
world NED (z down):

    z̈ = g − c + f_z/m + w2,   ċ = (c_cmd − c)/T1,

written in deviations δc = c − g: s = (z, ż, δc), u = δc_cmd, y = z. The hover-thrust scaling between
normalized and mass-normalized thrust cancels between the controller and the estimator, so it
does not appear. The position loop is the same 2nd-order design (10)-(11) with T4 and ζ, its
commanded acceleration going straight to thrust, c_cmd = g − a_cmd,z; T2, T3 and I play no part.
The thrust lag carries no process noise: the flight filter propagates it from the commands.

Each plant also carries the stage between the position loop's commanded acceleration a_cmd and u,
u = u_per_accel · a_cmd + inner_feedback · s, which the position controller (10)-(12) needs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from groundstation.config import Config
from groundstation.frames import GRAVITY_M_S2

# The ground-station config has no mocap rate; the sim (config/sim_vehicle.toml) and the arena
# stream poses at 100 Hz, and the discrete measurement σ is per frame.
MOCAP_PERIOD_S = 0.01
AXES = ("x", "z")
PITCH_INDEX = 1  # inertia_kg_m2 is (roll, pitch, yaw) about body FRD; 'x' rotates about pitch
AXIS_INDEX = {"x": 0, "z": 2}  # component of the per-axis [admittance] triples


@dataclass(frozen=True)
class Plant:
    """ṡ = A s + B u + A_K1 f + w,  y = C s + v,  w ~ (0, Q), v ~ (0, R): eq. (9), (23)."""

    axis: str
    state_names: tuple[str, ...]
    A: np.ndarray
    B: np.ndarray  # (n, 1)
    C: np.ndarray
    A_K1: np.ndarray  # (n, 1): how the external force enters ṡ; f_E = A_K1 f, eq. (9), (23)
    Q: np.ndarray  # continuous-time process-noise intensity on ṡ
    R: np.ndarray  # continuous-time measurement-noise intensity
    u_per_accel: float
    inner_feedback: np.ndarray  # (1, n)


def plant(cfg: Config, axis: str) -> Plant:
    if axis == "x":
        return _pitch_plant(cfg)
    if axis == "z":
        return _vertical_plant(cfg)
    raise ValueError(f"axis must be one of {AXES}, got {axis!r}")


def measurement_intensity(sigmas: list[float]) -> np.ndarray:
    """R_c = σ²·dt: the continuous white noise whose average over one mocap period has variance σ²."""
    return np.diag(np.square(sigmas)) * MOCAP_PERIOD_S


def _pitch_plant(cfg: Config) -> Plant:
    """Eq. (4)-(8) in the form (9); T1 from (6), T2 from the rate loop (7)."""
    v, e = cfg.vehicle, cfg.estimator
    inertia = v.inertia_kg_m2[PITCH_INDEX]
    t1, t2 = v.motor_time_constant_s, v.rate_time_constant_s[PITCH_INDEX]
    A = np.zeros((5, 5))
    A[0, 1] = 1.0
    A[1, 2] = GRAVITY_M_S2  # (4)
    A[2, 3] = 1.0
    A[3, 4] = 1.0 / inertia  # (5)
    A[4, 3] = -inertia / (t1 * t2)  # (6) with (7): the rate loop's feedback of θ̇
    A[4, 4] = -1.0 / t1
    B = np.zeros((5, 1))
    B[4, 0] = inertia / (t1 * t2)
    C = np.zeros((2, 5))
    C[0, 0] = C[1, 2] = 1.0  # (8)
    A_K1 = np.zeros((5, 1))
    A_K1[1, 0] = 1.0 / v.mass_kg
    # w2 on ẍ, w4 on θ̈ (the flight filter's intensities), and a small w5 on τ̇ so the filter
    # does not trust the modelled torque lag blindly; the flight filter's torque-noise value
    # has the right unit for it (N·m/√s).
    Q = np.diag([0.0, e.accel_noise_m_s2**2, 0.0, e.angular_accel_noise_rad_s2**2,
                 e.torque_noise_nm_per_sqrt_s**2])
    R = measurement_intensity([e.position_noise_m, e.attitude_noise_rad])
    # (10) gives θ_r = a_cmd/g and (12) gives u = (θ_r − θ)/T3
    t3 = cfg.controller.attitude_time_constant_s
    inner = np.zeros((1, 5))
    inner[0, 2] = -1.0 / t3
    return Plant("x", ("x", "ẋ", "θ", "θ̇", "τ"), A, B, C, A_K1, Q, R,
                 1.0 / (GRAVITY_M_S2 * t3), inner)


def _vertical_plant(cfg: Config) -> Plant:
    """The vertical model of the module docstring, in the form (9)."""
    v, e = cfg.vehicle, cfg.estimator
    t1 = v.motor_time_constant_s
    A = np.array([[0.0, 1.0, 0.0],
                  [0.0, 0.0, -1.0],  # NED: more thrust accelerates up, i.e. towards −z
                  [0.0, 0.0, -1.0 / t1]])
    B = np.array([[0.0], [0.0], [1.0 / t1]])
    C = np.array([[1.0, 0.0, 0.0]])
    A_K1 = np.array([[0.0], [1.0 / v.mass_kg], [0.0]])
    # no noise on δc: the flight filter propagates the thrust lag from the commands, untuned
    Q = np.diag([0.0, e.accel_noise_m_s2**2, 0.0])
    R = measurement_intensity([e.position_noise_m])
    # the flight controller's thrust is (g e3 − a_cmd)·body z, i.e. g − a_cmd,z at level attitude
    return Plant("z", ("z", "ż", "δc"), A, B, C, A_K1, Q, R, -1.0, np.zeros((1, 3)))
