"""What the estimator hands out: frozen snapshots, units and frames in the field names."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np


@dataclass(frozen=True)
class PredictedState:
    """Mean state at t_s (position, velocity, force world NED; rates, torque body FRD)."""

    t_s: float
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    rates_frd_rad_s: np.ndarray
    q_frd_to_ned: np.ndarray  # (w, x, y, z)
    force_ned_n: np.ndarray
    torque_frd_nm: np.ndarray


@dataclass(frozen=True)
class EstimatorState(PredictedState):
    """The filter's own estimate, with the force's 1-σ and the filter's health."""

    force_sigma_n: np.ndarray  # (3,) per NED axis, from P
    nis: float  # normalized innovation squared of the last pose update (χ² with 6 dof when consistent)
    healthy: bool  # finite, covariance bounded and positive definite; once false, only initialize() clears it
    imu_nis: float  # the same of the last accelerometer update (χ² with 3 dof); NaN before the first


class UpdateResult(NamedTuple):
    innovation: np.ndarray  # measurement minus prediction: a pose's (6,) [position NED m, attitude FRD rad],
    #                         an accelerometer sample's (3,) specific force body FRD m/s²
    nis: float
