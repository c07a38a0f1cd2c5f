"""The ground station behind the screen: the daemon's `Runtime`, on its own thread and event loop.

The UI thread never touches the runtime's objects. It reads `Frame`s that a publisher task on the
runtime's loop builds (`frame_from_runtime`) and hands over through a deque, and it drives the
runtime only through `asyncio.run_coroutine_threadsafe` (take-off, land, kill: they await acks) and
`loop.call_soon_threadsafe` (hold, admittance on/off, new M/D/K, threshold/dwell: immediate calls of
the `ControlLoop`). Screen refreshes therefore cost the control loop nothing but the GIL they hold.
Events (the runtime's `on_event`, acks and STATUSTEXTs from the link) come over another deque.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable

from groundstation.config import Config
from groundstation.flightlog import FlightLog
from groundstation.tui.frame import Frame, frame_from_runtime
from groundstation.types import Mode

PUBLISH_HZ = 20.0
SETPOINT_RATE_WINDOW_S = 1.0
STOP_TIMEOUT_S = 10.0
WARN, INFO, CMD, ACK = "warning", "info", "command", "ack"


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
    """Owns a `Runtime` on a dedicated thread. `runtime_factory(on_event) -> Runtime` is called there."""

    def __init__(self, cfg: Config, runtime_factory: Callable[..., Any], publish_hz: float = PUBLISH_HZ):
        self.cfg = cfg
        self._factory = runtime_factory
        self._period = 1.0 / publish_hz
        self.frames: deque[Frame] = deque(maxlen=256)  # runtime thread appends, UI thread pops
        self.events: deque[Event] = deque(maxlen=2000)
        self.rt: Any = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self.started = threading.Event()  # set when start() finished (or failed: see start_error)
        self.start_error: str | None = None
        self.stopped = threading.Event()
        self._stop: asyncio.Event | None = None
        self._thread: threading.Thread | None = None
        self._takeoff: concurrent.futures.Future | None = None
        self._sp_window: deque[tuple[float, int]] = deque()
        self.latest: Frame | None = None  # the newest frame, also for non-UI readers

    # ---- lifecycle (UI thread) --------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._main, name="groundstation-runtime", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> None:
        """Close the runtime (sockets, flight log) and end the thread. Does not land: see `land()`."""
        if self.loop is not None and not self.stopped.is_set():
            try:
                self.loop.call_soon_threadsafe(self._stop.set)
            except RuntimeError:  # the loop is already closed
                pass
        if self._thread is not None:
            self._thread.join(timeout_s)

    @property
    def running(self) -> bool:
        return self.rt is not None and self.start_error is None and not self.stopped.is_set()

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
            self.rt = self._factory(self._on_event)
            if hasattr(self.rt.link, "on_message"):
                self.rt.link.on_message = self._on_message
            publisher = asyncio.create_task(self._publish())
            await self.rt.start()
        except Exception as exc:  # noqa: BLE001 - shown to the operator, who can still quit
            self.start_error = f"{type(exc).__name__}: {exc}" if not isinstance(exc, TimeoutError) else str(exc)
            self._post(f"start failed: {self.start_error}", WARN)
        finally:
            self.started.set()
        await self._stop.wait()
        if publisher is not None:
            publisher.cancel()
        if self.rt is not None:
            try:
                await self.rt.close()
            except Exception as exc:  # noqa: BLE001
                self._post(f"close: {exc}", WARN)

    # ---- runtime thread ---------------------------------------------------------------------
    def _on_event(self, t: float, text: str) -> None:
        kind = CMD if text.startswith("operator: ") else _classify(text)
        self.events.append(Event(t, text, kind))

    def _post(self, text: str, kind: str = INFO) -> None:
        self.events.append(Event(time.monotonic(), text, kind))

    def _on_message(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind == "COMMAND_ACK":
            ok = msg.result == 0
            self.events.append(Event(time.monotonic(), f"ack {_command_name(msg.command)}: {_result_name(msg.result)}",
                                     ACK if ok else WARN))
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode(errors="replace")
            self.events.append(Event(time.monotonic(), f"vehicle: {text.rstrip(chr(0))}",
                                     WARN if msg.severity <= 4 else INFO))

    async def _publish(self) -> None:
        while True:
            try:
                if self.rt is not None and hasattr(self.rt, "loop"):
                    now = time.monotonic()
                    frame = frame_from_runtime(self.rt, now, self._setpoint_rate(now))
                    self.latest = frame
                    self.frames.append(frame)
            except Exception as exc:  # noqa: BLE001 - a bad frame must never stop the publisher
                self._post(f"status: {type(exc).__name__}: {exc}", WARN)
                await asyncio.sleep(1.0)
            await asyncio.sleep(self._period)

    def _setpoint_rate(self, now: float) -> float:
        sent = self.rt.link.status.counters.get("setpoints_sent", 0)
        w = self._sp_window
        w.append((now, sent))
        while len(w) > 2 and now - w[0][0] > SETPOINT_RATE_WINDOW_S:
            w.popleft()
        if len(w) < 2 or w[-1][0] <= w[0][0]:
            return 0.0
        return (w[-1][1] - w[0][1]) / (w[-1][0] - w[0][0])

    def _log(self, text: str) -> None:
        """An operator command: into the loop's event list, so the runtime logs it (flight log too)."""
        self.rt.loop.events.append((time.monotonic(), f"operator: {text}"))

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

    def takeoff(self) -> concurrent.futures.Future | None:
        if self._takeoff is not None and not self._takeoff.done():
            self._post("take-off already in progress", WARN)
            return self._takeoff

        async def go():
            self._log("arm + take-off")
            try:
                await self.rt.takeoff()
            except asyncio.CancelledError:
                self._post("take-off cancelled", WARN)
                raise
            except Exception as exc:  # noqa: BLE001 - FlightError, TimeoutError: shown, not fatal
                self._post(f"take-off failed: {exc}", WARN)
        self._takeoff = self._submit(go)
        return self._takeoff

    def land(self, timeout_s: float = 30.0) -> concurrent.futures.Future | None:
        """Land and wait for touchdown and disarm; the future's result is True when on the ground."""
        async def go():
            self._log("land")
            if self._takeoff is not None and not self._takeoff.done():
                self._takeoff.cancel()
                await asyncio.sleep(0)
            rt = self.rt
            if rt.loop.mode in (Mode.IDLE, Mode.LANDED) and rt.link.status.armed:
                ok = await rt.link.disarm()  # armed but never took off: just disarm
                self._post("disarmed" if ok else "disarm refused", INFO if ok else WARN)
                return ok
            return await rt.land(timeout_s)
        return self._submit(go)

    def kill(self) -> concurrent.futures.Future | None:
        async def go():
            self._log("KILL confirmed")
            if self._takeoff is not None and not self._takeoff.done():
                self._takeoff.cancel()
            await self.rt.kill()
        return self._submit(go)

    def hold(self) -> bool:
        def go():
            self._log("hold")
            self.rt.loop.hold(time.monotonic())
        return self._call(go)

    def set_admittance_enabled(self, enabled: bool) -> bool:
        def go():
            self._log(f"admittance {'on' if enabled else 'off'}")
            self.rt.loop.set_admittance_enabled(time.monotonic(), enabled)
        return self._call(go)

    def apply_config(self, new: Config, sections: set[str]) -> bool:
        """Make a validated config current: its admittance / switching sections take effect at once."""
        def go():
            now = time.monotonic()
            if "admittance" in sections:
                self.rt.loop.set_admittance_params(now, new.admittance)
            if "switching" in sections:
                self.rt.loop.set_switching_params(now, new.switching)
        if not self._call(go):
            return False
        self.cfg = new
        return True

    def note(self, text: str) -> None:
        """Put an operator note in the log (and the flight log, when running)."""
        if not self._call(self._log, text):
            self._post(f"operator: {text}", CMD)

    def pop_frames(self) -> list[Frame]:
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


def flight_runtime(cfg: Config, link_kind: str, vehicle_url: str | None, mocap: str | None,
                   log_stem: str | None = None) -> Callable[..., Any]:
    """The factory `RuntimeThread` calls: the daemon's wiring (`daemon.run`: the same link, mocap
    adapter, flight log and raw MAVLink log), built on the runtime's own thread and loop."""
    from groundstation.link.factory import open_link
    from groundstation.mocap.factory import open_adapter
    from groundstation.runtime import Runtime

    def make(on_event):
        log = FlightLog(cfg.log.dir, log_stem)
        link = open_link(cfg, link_kind, vehicle_url)
        if hasattr(link, "on_frame") and hasattr(log, "mavlink"):
            link.on_frame = log.mavlink  # as the daemon does: the raw MAVLink stream into the flight's .tlog
        try:
            adapter = open_adapter(cfg, mocap)
        except Exception:
            link.close()
            log.close()
            raise
        rt = Runtime(cfg, link, adapter, log, on_event)
        on_event(time.monotonic(), f"flight log: {log.path}")
        return rt
    return make


_COMMANDS = {400: "arm/disarm", 176: "set mode", 21: "land", 511: "message interval", 512: "request message",
             520: "capabilities"}
_RESULTS = {0: "accepted", 1: "temporarily rejected", 2: "denied", 3: "unsupported", 4: "failed", 5: "in progress",
            6: "cancelled"}


def _command_name(cmd: int) -> str:
    return _COMMANDS.get(cmd, f"command {cmd}")


def _result_name(result: int) -> str:
    return _RESULTS.get(result, f"result {result}")
