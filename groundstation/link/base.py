"""The vehicle-link interface the runtime drives. Implementations: `mavlink.MavlinkLink`."""

from __future__ import annotations

from typing import Protocol

from groundstation.config import Config

from groundstation.types import Command, Pose, VehicleStatus


# ODOMETRY.pose_covariance is the upper triangle of a 6x6 matrix: these are its diagonal entries
_POSE_COV_DIAGONAL = (0, 6, 11, 15, 18, 20)


def odometry_pose_covariance(cfg: Config, unknown: float | None) -> list:
    """ODOMETRY.pose_covariance from the mocap noise the estimator assumes: position m², attitude
    rad² on the diagonal, `unknown` (NaN on the wire) everywhere else."""
    cov = [unknown] * 21
    pos_var, att_var = cfg.estimator.position_noise_m**2, cfg.estimator.attitude_noise_rad**2
    for i, idx in enumerate(_POSE_COV_DIAGONAL):
        cov[idx] = pos_var if i < 3 else att_var
    return cov


class VehicleLink(Protocol):
    status: VehicleStatus

    async def connect(self) -> None:
        """Wait for the vehicle's heartbeat (raises TimeoutError) and start our own."""

    def send(self, cmd: Command, pose: Pose | None = None) -> bool:
        """Send one attitude-rate / thrust setpoint; refuses (False) anything non-finite. With
        `pose`, also forward it as external vision (send_pose), in the same datagram where the
        link can (a refused setpoint does not hold the pose back)."""

    def send_pose(self, pose: Pose) -> None:
        """Forward a mocap pose to the vehicle as external vision."""

    async def arm(self) -> bool: ...

    async def disarm(self, force: bool = False) -> bool: ...

    async def set_offboard(self) -> bool: ...

    async def land(self) -> bool:
        """Ask the autopilot to land by itself (AUTO.LAND)."""

    async def read_param(self, name: str) -> float | None: ...

    def close(self) -> None: ...
