"""The vehicle-link interface the runtime drives. Implementations: `mavlink.MavlinkLink`."""

from __future__ import annotations

from typing import Protocol

from groundstation.types import Command, Pose, VehicleStatus


class VehicleLink(Protocol):
    status: VehicleStatus

    async def connect(self) -> None:
        """Wait for the vehicle's heartbeat (raises TimeoutError) and start our own."""

    def send(self, cmd: Command) -> bool:
        """Send one attitude-rate / thrust setpoint; refuses (False) anything non-finite."""

    def send_pose(self, pose: Pose) -> None:
        """Forward a mocap pose to the vehicle as external vision."""

    async def arm(self) -> bool: ...

    async def disarm(self, force: bool = False) -> bool: ...

    async def set_offboard(self) -> bool: ...

    async def land(self) -> bool:
        """Ask the autopilot to land by itself (AUTO.LAND)."""

    async def read_param(self, name: str) -> float | None: ...

    def close(self) -> None: ...
