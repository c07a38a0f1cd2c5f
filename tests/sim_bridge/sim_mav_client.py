"""A small ground-station side for the sim_bridge tests: a real pymavlink socket on 127.0.0.1.

It binds `udpin:127.0.0.1:0` (a free port chosen by the kernel) and polls without blocking, so an
in-process vehicle on the same asyncio loop keeps running while a test waits.
"""

from __future__ import annotations

import asyncio
import os
import time
from collections.abc import Callable, Sequence
from typing import Any

os.environ["MAVLINK20"] = "1"  # before pymavlink's mavutil is imported
from pymavlink import mavutil  # noqa: E402

GCS_SYSID = 255
GCS_COMPID = 190
POLL_S = 0.002


class MavClient:
    """The test's MAVLink peer; `vehicle_url` is what the vehicle should connect to."""

    def __init__(self) -> None:
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=GCS_SYSID, source_component=GCS_COMPID)
        self.port = self.conn.port.getsockname()[1]
        self.vehicle_url = f"udpout:127.0.0.1:{self.port}"
        self.thrust_norm = 0.0
        self.rates_frd_rad_s: Sequence[float] = (0.0, 0.0, 0.0)
        self.target_system = 1
        self._stream_task: asyncio.Task | None = None

    @property
    def mav(self) -> Any:
        return self.conn.mav

    async def recv(self, types: str | Sequence[str], timeout_s: float = 2.0, where: Callable[[Any], bool] | None = None) -> Any:
        """The next message of these types (satisfying `where`), or AssertionError after timeout_s."""
        wanted = [types] if isinstance(types, str) else list(types)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = self.conn.recv_match(type=wanted, blocking=False)
            if msg is None:
                await asyncio.sleep(POLL_S)
            elif where is None or where(msg):
                return msg
        raise AssertionError(f"no {wanted} within {timeout_s} s")

    async def collect(self, types: str | Sequence[str], duration_s: float) -> list[Any]:
        """All messages of these types that arrive within duration_s."""
        wanted = [types] if isinstance(types, str) else list(types)
        found = []
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:
            msg = self.conn.recv_match(type=wanted, blocking=False)
            if msg is None:
                await asyncio.sleep(POLL_S)
            else:
                found.append(msg)
        return found

    def drain(self) -> None:
        while self.conn.recv_match(blocking=False) is not None:
            pass

    async def command(self, command: int, *params: float, timeout_s: float = 1.0) -> Any:
        """COMMAND_LONG to the vehicle; return its COMMAND_ACK for this command."""
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(self.target_system, 1, command, 0, *p)
        return await self.recv("COMMAND_ACK", timeout_s, where=lambda m: m.command == command)

    def send_setpoint(self, thrust_norm: float, rates_frd_rad_s: Sequence[float], target_system: int | None = None) -> None:
        """SET_ATTITUDE_TARGET, body rates (FRD, rad/s) + thrust, attitude ignored (type_mask 128)."""
        target = self.target_system if target_system is None else target_system
        ms = int(time.monotonic() * 1000) & 0xFFFFFFFF
        self.mav.set_attitude_target_send(ms, target, 1, 128, [1.0, 0.0, 0.0, 0.0], *rates_frd_rad_s, thrust_norm)

    def start_stream(self, rate_hz: float = 50.0) -> None:
        """Send `thrust_norm` / `rates_frd_rad_s` (change them any time) at rate_hz until stop_stream()."""

        async def stream() -> None:
            period_s = 1.0 / rate_hz
            next_s = time.monotonic()
            while True:
                self.send_setpoint(self.thrust_norm, self.rates_frd_rad_s)
                next_s += period_s
                await asyncio.sleep(max(next_s - time.monotonic(), 0.0))

        self._stream_task = asyncio.create_task(stream())

    async def stop_stream(self) -> None:
        if self._stream_task is not None:
            self._stream_task.cancel()
            await asyncio.gather(self._stream_task, return_exceptions=True)
            self._stream_task = None

    async def close(self) -> None:
        await self.stop_stream()
        self.conn.close()
