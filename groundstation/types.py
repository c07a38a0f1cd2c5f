"""Values that cross module boundaries. Units and frames are in the field names."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np


@dataclass(frozen=True)
class Pose:
    """A motion-capture sample of one rigid body.

    `t_s` is the capture time on the ground station's monotonic clock (time.monotonic()), already
    corrected for the transport latency where the mocap protocol carries a timestamp.
    """

    t_s: float
    position_ned_m: np.ndarray  # (3,) world NED
    q_frd_to_ned: np.ndarray  # (4,) w, x, y, z; rotates body FRD into world NED
    body: str = ""
    received_s: float = 0.0  # arrival time, monotonic clock


@dataclass(frozen=True)
class Command:
    """What one control tick sends: collective thrust and body rates, as SET_ATTITUDE_TARGET."""

    t_s: float
    thrust_norm: float  # 0..1, PX4's normalized collective thrust
    rates_frd_rad_s: np.ndarray  # (3,) roll, pitch, yaw rate in body FRD

    @staticmethod
    def idle(t_s: float) -> "Command":
        return Command(t_s, 0.0, np.zeros(3))


class Mode(str, Enum):
    """The ground station's control mode, as shown to the operator."""

    IDLE = "idle"  # on the ground, not flying
    TAKEOFF = "takeoff"
    CALIBRATING = "calibrating"  # hovering, identifying hover thrust and force offset
    POSITION = "position"  # holding the reference; admittance armed, waiting for a push
    INTERACTION = "interaction"  # the admittance controller shapes the reference
    LANDING = "landing"
    LANDED = "landed"
    FAILSAFE = "failsafe"  # the autopilot is asked to land by itself
    LINK_LOST = "link-lost"  # nothing is commanded until the operator resumes


class LandedState(int, Enum):
    """MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass
class VehicleStatus:
    """What the vehicle tells about itself (from HEARTBEAT, EXTENDED_SYS_STATE, acks, params)."""

    connected: bool = False
    armed: bool = False
    custom_mode: int = 0
    flight_mode: str = "unknown"  # PX4 name, e.g. "OFFBOARD", "AUTO.LAND"
    landed_state: LandedState = LandedState.UNDEFINED
    system_status: int = 0
    heartbeat_t_s: float = float("-inf")  # monotonic time of the last heartbeat
    last_rx_t_s: float = float("-inf")  # monotonic time of the last message of any kind from it
    hover_thrust_param: float | None = None  # MPC_THR_HOVER as read from the vehicle
    counters: dict[str, int] = field(default_factory=dict)
