"""The ground station behind the screen: the daemon's runtimes (one per vehicle), on their own thread
and event loop.

The runtimes are built by `groundstation.fleet.build`, the daemon's wiring: one `Runtime` per vehicle
of the config (`Config.fleet()`), the mocap stream shared and demultiplexed by body. The UI thread
never touches their objects. It reads frame sets (one `Frame` per vehicle, in fleet order) that a
publisher task on the runtimes' loop builds (`frame_from_runtime`) and hands over through a deque,
and it drives them only through `asyncio.run_coroutine_threadsafe` (take-off, land, kill, resume:
they await acks; they act on every vehicle) and `loop.call_soon_threadsafe` (hold, admittance
on/off, new M/D/K, threshold/dwell: immediate calls of one vehicle's `ControlLoop`). Screen refreshes
therefore cost the control loops nothing but the GIL they hold. Events (the runtimes' `on_event`,
acks and STATUSTEXTs from the links; "v<sysid>: " in front when there are several) come over
another deque.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import re
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable

from groundstation.config import Config
from groundstation.tui.frame import Frame, frame_from_runtime
from groundstation.types import Mode

PUBLISH_HZ = 20.0
SETPOINT_RATE_WINDOW_S = 1.0
STOP_TIMEOUT_S = 10.0
WARN, INFO, CMD, ACK = "warning", "info", "command", "ack"
_VEHICLE_PREFIX = re.compile(r"^v\d+: ")


@dataclass(frozen=True)
class Event:
    t: float  # monotonic
    text: str
    kind: str = INFO  # info | command | ack | warning


def _classify(text: str) -> str:
    low = text.lower()
    if any(w in low for w in ("fail", "refused", "not ", "error", "kill", "lost", "no mocap", "timeout")):
        return WARN
    return INFO


class RuntimeThread:
    """Owns a fleet of `Runtime`s on a dedicated thread. `fleet_factory(on_event) -> Fleet` (see
    `fleet_factory`) is called there; `cfg`'s fleet (`Config.fleet()`) says how many vehicles."""

    def __init__(self, cfg: Config, fleet_factory: Callable[..., Any], publish_hz: float = PUBLISH_HZ):
        self.cfg = cfg
        self.cfgs: list[Config] = cfg.fleet()  # each vehicle's config in force (edits change them)
        self._factory = fleet_factory
        self._period = 1.0 / publish_hz
        self.publish_hz = publish_hz
        self.frames: deque[tuple[Frame, ...]] = deque(maxlen=256)  # runtime thread appends, UI thread pops
        self.events: deque[Event] = deque(maxlen=2000)
        self.fleet: Any = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self.started = threading.Event()  # set when start() finished (or failed: see start_error)
        self.start_error: str | None = None
        self.stopped = threading.Event()
        self._stop: asyncio.Event | None = None
        self._thread: threading.Thread | None = None
        self._takeoff: concurrent.futures.Future | None = None
        self._sp_windows: list[deque[tuple[float, int]]] = []
        self.latest: tuple[Frame, ...] | None = None  # the newest frame set, also for non-UI readers

    @property
    def count(self) -> int:
        return len(self.cfgs)

    @property
    def runtimes(self) -> list[Any]:
        return self.fleet.runtimes if self.fleet is not None else []

    # ---- lifecycle (UI thread) --------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._main, name="groundstation-runtime", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> None:
        """Close the runtimes (sockets, flight logs) and end the thread. Does not land: see `land()`."""
        if self.loop is not None and not self.stopped.is_set():
            try:
                self.loop.call_soon_threadsafe(self._stop.set)
            except RuntimeError:  # the loop is already closed
                pass
        if self._thread is not None:
            self._thread.join(timeout_s)

    @property
    def running(self) -> bool:
        return self.fleet is not None and self.start_error is None and not self.stopped.is_set()

    def _main(self) -> None:
        self.loop = asyncio.new_event_loop()
        asyncio.set_event_loop(self.loop)
        try:
            self.loop.run_until_complete(self._run())
        finally:
            self.loop.close()
            self.stopped.set()
            self.started.set()

    async def _run(self) -> None:
        self._stop = asyncio.Event()
        publisher = None
        try:
            self.fleet = self._factory(self._on_event)
            several = len(self.fleet.runtimes) > 1
            self._sp_windows = [deque() for _ in self.fleet.runtimes]
            for rt in self.fleet.runtimes:
                prefix = f"v{rt.cfg.vehicle.sysid}: " if several else ""
                if hasattr(rt.link, "on_message"):
                    rt.link.on_message = (lambda p: lambda msg: self._on_message(msg, p))(prefix)
                if rt.log is not None:
                    self._post(f"{prefix}flight log: {rt.log.path}")
            publisher = asyncio.create_task(self._publish())
            await self.fleet.start()
        except Exception as exc:  # noqa: BLE001 - shown to the operator, who can still quit
            self.start_error = f"{type(exc).__name__}: {exc}" if not isinstance(exc, TimeoutError) else str(exc)
            self._post(f"start failed: {self.start_error}", WARN)
        finally:
            self.started.set()
        await self._stop.wait()
        if publisher is not None:
            publisher.cancel()
        if self.fleet is not None:
            try:
                await self.fleet.close()
            except Exception as exc:  # noqa: BLE001
                self._post(f"close: {exc}", WARN)

    # ---- runtime thread ---------------------------------------------------------------------
    def _on_event(self, t: float, text: str) -> None:
        kind = CMD if _VEHICLE_PREFIX.sub("", text).startswith("operator: ") else _classify(text)
        self.events.append(Event(t, text, kind))

    def _post(self, text: str, kind: str = INFO) -> None:
        self.events.append(Event(time.monotonic(), text, kind))

    def _on_message(self, msg: Any, prefix: str = "") -> None:
        kind = msg.get_type()
        if kind == "COMMAND_ACK":
            ok = msg.result == 0
            self.events.append(Event(time.monotonic(),
                                     f"{prefix}ack {_command_name(msg.command)}: {_result_name(msg.result)}",
                                     ACK if ok else WARN))
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode(errors="replace")
            self.events.append(Event(time.monotonic(), f"{prefix}vehicle: {text.rstrip(chr(0))}",
                                     WARN if msg.severity <= 4 else INFO))

    async def _publish(self) -> None:
        while True:
            try:
                if self.fleet is not None:
                    now = time.monotonic()
                    frames = tuple(frame_from_runtime(rt, now, self._setpoint_rate(i, rt, now))
                                   for i, rt in enumerate(self.fleet.runtimes))
                    self.latest = frames
                    self.frames.append(frames)
            except Exception as exc:  # noqa: BLE001 - a bad frame must never stop the publisher
                self._post(f"status: {type(exc).__name__}: {exc}", WARN)
                await asyncio.sleep(1.0)
            await asyncio.sleep(self._period)

    def _setpoint_rate(self, index: int, rt: Any, now: float) -> float:
        sent = rt.link.status.counters.get("setpoints_sent", 0)
        w = self._sp_windows[index]
        w.append((now, sent))
        while len(w) > 2 and now - w[0][0] > SETPOINT_RATE_WINDOW_S:
            w.popleft()
        if len(w) < 2 or w[-1][0] <= w[0][0]:
            return 0.0
        return (w[-1][1] - w[0][1]) / (w[-1][0] - w[0][0])

    def _log(self, text: str, rt: Any = None) -> None:
        """An operator command: into the loop's event list of one vehicle (default: every one), so
        its runtime logs it (its flight log too)."""
        for r in ([rt] if rt is not None else self.runtimes):
            r.loop.events.append((time.monotonic(), f"operator: {text}"))

    def _prefix(self, rt: Any) -> str:
        return f"v{rt.cfg.vehicle.sysid}: " if len(self.runtimes) > 1 else ""

    # ---- commands (UI thread) ---------------------------------------------------------------
    def _submit(self, coro_fn: Callable[[], Any]) -> concurrent.futures.Future | None:
        if not self.running:
            return None
        return asyncio.run_coroutine_threadsafe(coro_fn(), self.loop)

    def _call(self, fn: Callable[..., Any], *args: Any) -> bool:
        if not self.running:
            return False
        self.loop.call_soon_threadsafe(fn, *args)
        return True

    def _runtime(self, index: int) -> Any:
        return self.runtimes[index]

    def takeoff(self) -> concurrent.futures.Future | None:
        """Arm and take off every vehicle on the ground (idle or landed), all at once."""
        if self._takeoff is not None and not self._takeoff.done():
            self._post("take-off already in progress", WARN)
            return self._takeoff

        async def one(rt):
            self._log("arm + take-off", rt)
            try:
                await rt.takeoff()
            except asyncio.CancelledError:
                self._post(f"{self._prefix(rt)}take-off cancelled", WARN)
                raise
            except Exception as exc:  # noqa: BLE001 - FlightError, TimeoutError: shown, not fatal
                self._post(f"{self._prefix(rt)}take-off failed: {exc}", WARN)

        async def go():
            ground = [rt for rt in self.runtimes if rt.loop.mode in (Mode.IDLE, Mode.LANDED)]
            if not ground:
                self._post("take-off: no vehicle on the ground", WARN)
                return
            await asyncio.gather(*(one(rt) for rt in ground))
        self._takeoff = self._submit(go)
        return self._takeoff

    def land(self, timeout_s: float = 30.0) -> concurrent.futures.Future | None:
        """Land every vehicle and wait for touchdown and disarm; the future's result is True when
        all of them are on the ground."""
        async def one(rt):
            self._log("land", rt)
            if rt.loop.mode in (Mode.IDLE, Mode.LANDED) and rt.link.status.armed:
                ok = await rt.link.disarm()  # armed but never took off: just disarm
                self._post(f"{self._prefix(rt)}{'disarmed' if ok else 'disarm refused'}", INFO if ok else WARN)
                return ok
            return await rt.land(timeout_s)

        async def go():
            if self._takeoff is not None and not self._takeoff.done():
                self._takeoff.cancel()
                await asyncio.sleep(0)
            return all(await asyncio.gather(*(one(rt) for rt in self.runtimes)))
        return self._submit(go)

    def kill(self) -> concurrent.futures.Future | None:
        """Forced disarm of every vehicle (a kill switch stops everything)."""
        async def go():
            self._log("KILL confirmed")
            if self._takeoff is not None and not self._takeoff.done():
                self._takeoff.cancel()
            await self.fleet.kill()
        return self._submit(go)

    def resume(self) -> concurrent.futures.Future | None:
        """The operator's go-ahead after a link loss, to every vehicle waiting for one."""
        async def go():
            waiting = [rt for rt in self.runtimes if rt.loop.mode == Mode.LINK_LOST]
            if not waiting:
                self._post("resume: no vehicle waits for a go-ahead (link lost)", WARN)
                return False
            for rt in waiting:
                self._log("resume", rt)
            return all(await asyncio.gather(*(rt.resume() for rt in waiting)))
        return self._submit(go)

    def hold(self, index: int = 0) -> bool:
        def go():
            rt = self._runtime(index)
            self._log("hold", rt)
            rt.loop.hold(time.monotonic())
        return self._call(go)

    def set_admittance_enabled(self, enabled: bool, index: int = 0) -> bool:
        def go():
            rt = self._runtime(index)
            self._log(f"admittance {'on' if enabled else 'off'}", rt)
            rt.loop.set_admittance_enabled(time.monotonic(), enabled)
        return self._call(go)

    def apply_config(self, new: Config, sections: set[str], index: int = 0) -> bool:
        """Make a validated config current for one vehicle: its admittance / switching sections take
        effect at once."""
        def go():
            rt, now = self._runtime(index), time.monotonic()
            if "admittance" in sections:
                rt.loop.set_admittance_params(now, new.admittance)
            if "switching" in sections:
                rt.loop.set_switching_params(now, new.switching)
        if not self._call(go):
            return False
        self.cfgs[index] = new
        if self.count == 1:
            self.cfg = new
        return True

    def note(self, text: str) -> None:
        """Put an operator note in the log (and the flight logs, when running)."""
        if not self._call(self._log, text):
            self._post(f"operator: {text}", CMD)

    def pop_frames(self) -> list[tuple[Frame, ...]]:
        out = []
        while True:
            try:
                out.append(self.frames.popleft())
            except IndexError:
                return out

    def pop_events(self) -> list[Event]:
        out = []
        while True:
            try:
                out.append(self.events.popleft())
            except IndexError:
                return out


def fleet_factory(cfg: Config, link_kind: str, vehicle_url: str | None, mocap: str | None,
                  log_stem: str | None = None) -> Callable[..., Any]:
    """The factory `RuntimeThread` calls: `groundstation.fleet.build`, the daemon's wiring (the same
    links, mocap adapters, flight logs and raw MAVLink logs), on the runtimes' own thread and loop."""
    from groundstation import fleet

    def make(on_event):
        return fleet.build(cfg, link_kind, vehicle_url, mocap, log_stem, on_event)
    return make


_COMMANDS = {400: "arm/disarm", 176: "set mode", 21: "land", 511: "message interval", 512: "request message",
             520: "capabilities"}
_RESULTS = {0: "accepted", 1: "temporarily rejected", 2: "denied", 3: "unsupported", 4: "failed", 5: "in progress",
            6: "cancelled"}


def _command_name(cmd: int) -> str:
    return _COMMANDS.get(cmd, f"command {cmd}")


def _result_name(result: int) -> str:
    return _RESULTS.get(result, f"result {result}")
