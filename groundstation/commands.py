"""The operator's commands on a running fleet, on the daemon's event loop (the control socket's).

Take-off, land, kill and resume act on every vehicle (a kill switch stops everything); hold,
admittance on/off and parameter edits on one (its index in fleet order). Each command is written
into the vehicle's loop events as `operator: ...`, so it is in the flight log's events and on every
attached screen.
"""

from __future__ import annotations

import asyncio
import time
from typing import Callable

from groundstation.config import Config, ConfigError
from groundstation.fleet import Fleet
from groundstation.runtime import Runtime
from groundstation.tui import edit
from groundstation.types import Mode

Post = Callable[[str], None]  # a warning for the screens (not a flight event)


class FleetCommands:
    def __init__(self, fleet: Fleet, warn: Post):
        self.fleet = fleet
        self.cfgs: list[Config] = [rt.cfg for rt in fleet.runtimes]  # each vehicle's config in force (edits change it)
        self._warn = warn
        self._takeoff: asyncio.Task | None = None

    @property
    def runtimes(self) -> list[Runtime]:
        return self.fleet.runtimes

    def _log(self, text: str, rt: Runtime | None = None) -> None:
        """An operator command into the loop events of one vehicle (default: every one)."""
        for r in ([rt] if rt is not None else self.runtimes):
            r.loop.events.append((time.monotonic(), f"operator: {text}"))

    def _prefix(self, rt: Runtime) -> str:
        return f"v{rt.cfg.vehicle.sysid}: " if len(self.runtimes) > 1 else ""

    # ---- every vehicle ----------------------------------------------------------------------
    async def takeoff(self) -> bool:
        """Arm and take off every vehicle on the ground (idle or landed), all at once."""
        if self._takeoff is not None and not self._takeoff.done():
            self._warn("take-off already in progress")
            return False
        ground = [rt for rt in self.runtimes if rt.loop.mode in (Mode.IDLE, Mode.LANDED)]
        if not ground:
            self._warn("take-off: no vehicle on the ground")
            return False
        self._takeoff = asyncio.ensure_future(asyncio.gather(*(self._takeoff_one(rt) for rt in ground)))
        try:
            return all(await self._takeoff)
        except asyncio.CancelledError:
            if self._takeoff.cancelled():  # a land or a kill cancelled the take-off, not this command
                return False
            raise

    async def _takeoff_one(self, rt: Runtime) -> bool:
        self._log("arm + take-off", rt)
        try:
            await rt.takeoff()
            return True
        except asyncio.CancelledError:
            self._warn(f"{self._prefix(rt)}take-off cancelled")
            raise
        except Exception as exc:  # noqa: BLE001 - FlightError, TimeoutError: shown, not fatal
            self._warn(f"{self._prefix(rt)}take-off failed: {exc}")
            return False

    def _cancel_takeoff(self) -> None:
        if self._takeoff is not None and not self._takeoff.done():
            self._takeoff.cancel()

    async def land(self, timeout_s: float = 30.0) -> bool:
        """Land every vehicle; True once all of them are on the ground and disarmed."""
        self._cancel_takeoff()
        await asyncio.sleep(0)
        return all(await asyncio.gather(*(self._land_one(rt, timeout_s) for rt in self.runtimes)))

    async def _land_one(self, rt: Runtime, timeout_s: float) -> bool:
        self._log("land", rt)
        if rt.loop.mode in (Mode.IDLE, Mode.LANDED) and rt.link.status.armed:
            ok = await rt.link.disarm()  # armed but never took off: just disarm
            if not ok:
                self._warn(f"{self._prefix(rt)}disarm refused")
            return ok
        return await rt.land(timeout_s)

    async def kill(self) -> bool:
        """Forced disarm of every vehicle."""
        self._log("KILL confirmed")
        self._cancel_takeoff()
        await self.fleet.kill()
        return not any(rt.link.status.armed for rt in self.runtimes)

    async def resume(self) -> bool:
        """The operator's go-ahead after a link loss, to every vehicle waiting for one."""
        waiting = [rt for rt in self.runtimes if rt.loop.mode == Mode.LINK_LOST]
        if not waiting:
            self._warn("resume: no vehicle waits for a go-ahead (link lost)")
            return False
        for rt in waiting:
            self._log("resume", rt)
        return all(await asyncio.gather(*(rt.resume() for rt in waiting)))

    def hold_all(self) -> int:
        """Nobody holds the controls: a vehicle in interaction brakes and holds where it is, and the
        others go on with what they do (hold, land). How many fly."""
        for rt in self.runtimes:
            rt.loop.hold(time.monotonic())
        return sum(rt.loop.mode not in (Mode.IDLE, Mode.LANDED) for rt in self.runtimes)

    # ---- one vehicle ------------------------------------------------------------------------
    def hold(self, index: int) -> None:
        rt = self.runtimes[index]
        self._log("hold", rt)
        rt.loop.hold(time.monotonic())

    def set_admittance_enabled(self, index: int, enabled: bool) -> None:
        rt = self.runtimes[index]
        self._log(f"admittance {'on' if enabled else 'off'}", rt)
        rt.loop.set_admittance_enabled(time.monotonic(), enabled)

    def edit(self, index: int, text: str) -> bool:
        """An edit line (`groundstation.tui.edit`) for one vehicle: parsed and validated against its
        config in force, then judged by the near-hover analysis and the noise floor
        (`ControlLoop.retune`, `groundstation.tuning`) and in force at once between two ticks.
        ConfigError (one line: which block, which eigenvalue) if refused, and nothing changes;
        False if it changes nothing."""
        old = self.cfgs[index]
        new, changed = edit.parse(old, text)
        if not changed:
            return False
        rt, now = self.runtimes[index], time.monotonic()
        self._log(f"edit {text.strip()}", rt)
        for section in sorted(changed):
            was, now_is = getattr(old, section), getattr(new, section)
            values = {f: getattr(now_is, f) for f in type(now_is).__dataclass_fields__
                      if getattr(now_is, f) != getattr(was, f)}
            ok, why = rt.loop.retune(now, section, values)
            if not ok:
                raise ConfigError(why)
        self.cfgs[index] = new
        return True
