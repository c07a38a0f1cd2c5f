"""`groundstation tui`: the operator's screen and keyboard on the daemon's ground station.

The `Runtime` runs on its own thread (`RuntimeThread`); this app reads the frames it publishes at
`PUBLISH_HZ` and redraws at `refresh_hz` (≥ 10 Hz), and sends commands back through the runtime's
event loop. Keys (in the footer): t arm + take off, l land, h hold, a admittance on/off, e edit
M/D/K/threshold/dwell, k then y (within 2 s) KILL, q quit (lands first and waits for the disarm);
with a hand port (`--sim`): arrows / PgUp / PgDn push the simulated vehicle while held.
"""

from __future__ import annotations

import asyncio
import gc
import sys
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal
from textual.widgets import Footer

from groundstation.config import Config, ConfigError
from groundstation.tui import edit
from groundstation.tui.backend import CMD, INFO, WARN, Event, RuntimeThread, flight_runtime
from groundstation.tui.frame import Frame, History
from groundstation.tui.hand import KEYS as HAND_KEYS
from groundstation.tui.hand import SEND_HZ, Hand, parse_address
from groundstation.tui.widgets import (EventLog, ForceBar, ForcePlot, ModeBanner, ParamEditor, ParamsPanel,
                                       StatePanel, VehiclePanel)

REFRESH_HZ = 10.0
PLOT_EVERY = 1  # redraw the plot (the costliest widget) on every PLOT_EVERY-th refresh
KILL_CONFIRM_S = 2.0
PLOT_SPAN_S = 15.0
EXIT_LAND_TIMEOUT_S = 40.0
# The UI and the control loop share the GIL: a thread waking up for a mocap datagram waits up to one
# switch interval (CPython's default: 5 ms) for a busy UI thread to let go, at every I/O call.
GIL_SWITCH_INTERVAL_S = 0.0005
# A full (generation 2) garbage collection walks every object in the process (Textual's too) with the
# GIL held: 45–70 ms measured, a stall of the control loop. gc.freeze() moves what is alive into a
# permanent generation the collector no longer walks; it is cheap (no traversal) and repeated, so
# long-lived objects made later (log lines, the plot's history) are frozen too.
GC_FREEZE_EVERY_S = 20.0


@dataclass
class TuiOptions:
    vehicle_url: str | None = None
    link: str = "mavlink"
    mocap: str | None = None
    hand_address: str | None = None  # HOST:PORT of a simulated vehicle's hand port
    hand_force_n: float = 1.5
    takeoff: bool = False  # take off as soon as the vehicle is there (the demo)
    duration_s: float | None = None  # land this long after the take-off (the demo)
    log_stem: str | None = None
    refresh_hz: float = REFRESH_HZ
    subtitle: str = ""  # e.g. "sim, scenario fig4"


class GroundStationApp(App):
    """With `backend=None` the app only shows what `show()` is given (snapshot tests, screenshots)."""

    TITLE = "groundstation"
    ENABLE_COMMAND_PALETTE = False
    AUTO_FOCUS = None  # the keys belong to the app; only the edit line takes focus, while open
    CSS = """
    Screen { layout: vertical; }
    #top { height: 3; }
    Footer { height: 1; }
    """
    BINDINGS = [
        Binding("t", "takeoff", "take off"),
        Binding("l", "land", "land"),
        Binding("h", "hold", "hold"),
        Binding("a", "toggle_admittance", "admit."),
        Binding("e", "edit", "edit"),
        Binding("k", "kill", "KILL"),
        Binding("y", "confirm_kill", "confirm", show=False),
        Binding("escape", "cancel", "cancel", show=False),
        Binding("q", "quit", "quit"),
        Binding("ctrl+s", "screenshot", "screenshot", show=False),
        Binding("up", "push('up')", "push", key_display="↑↓←→⇞⇟"),
        *[Binding(k, f"push('{k}')", "push", show=False) for k in HAND_KEYS if k != "up"],
    ]

    def __init__(self, backend: RuntimeThread | None = None, opts: TuiOptions | None = None,
                 hand: Hand | None = None, t0: float | None = None):
        super().__init__()
        self.backend = backend
        self.opts = opts or TuiOptions()
        self.hand = hand
        self.t0 = time.monotonic() if t0 is None else t0
        self.history = History(PLOT_SPAN_S)
        self.latest = Frame(t=self.t0)
        self.exit_code = 0
        self._shown = 0
        self.recent_events: deque[Event] = deque(maxlen=100)  # what the log pane got (for recordings)
        self._exiting = False
        self._stopped_logged = False
        self._kill_deadline: float | None = None
        self._quit_future = None
        self._quit_anyway = False
        self._took_off_at: float | None = None
        self._auto_takeoff_done = False
        self._auto_land_done = False
        if self.opts.subtitle:
            self.sub_title = self.opts.subtitle

    # ---- layout -----------------------------------------------------------------------------
    def compose(self) -> ComposeResult:
        with Horizontal(id="top"):
            yield ModeBanner(id="mode")
            yield VehiclePanel(id="vehicle")
        yield ForceBar(id="forcebar")
        yield ForcePlot(self.history, id="plot")
        yield StatePanel(id="state")
        yield ParamsPanel(id="params")
        log = EventLog(t0=self.t0, id="log")
        log.can_focus = False  # arrows and PgUp/PgDn are the hand, not scrolling
        yield log
        yield ParamEditor(id="editor")
        yield Footer()

    def on_mount(self) -> None:
        self.call_after_refresh(self.screen.refresh_bindings)  # nothing takes focus: show the footer anyway
        if self.backend is not None:
            self.set_interval(1.0 / self.opts.refresh_hz, self._refresh)
        if self.hand is not None:
            self.set_interval(1.0 / SEND_HZ, self._hand_tick)
        if self.backend is not None:
            self.set_timer(1.0, self._freeze_heap)
            self.set_interval(GC_FREEZE_EVERY_S, self._freeze_heap)

    def check_action(self, action: str, parameters: tuple) -> bool | None:
        if action == "push" and self.hand is None:
            return False  # no hand port: the keys are not shown and do nothing
        return True

    # ---- what the screen shows --------------------------------------------------------------
    def show(self, frame: Frame, samples=None, events: list[Event] = ()) -> None:
        """Draw this frame (and optionally replace the plot's history and add log lines)."""
        if samples is not None:
            self.history.samples.clear()
            self.history.extend(samples)
        if self.hand is not None and frame.hand is None:
            frame = frame.replace(hand=self.hand.force())
        self.latest = frame
        self._shown += 1
        for wid in ("#mode", "#vehicle", "#forcebar", "#state", "#params"):
            self.query_one(wid).show(frame)
        if samples is not None or self._shown % PLOT_EVERY == 0:
            self.query_one(ForcePlot).show(frame)
        log = self.query_one(EventLog)
        for ev in events:
            log.add(ev)
            self.recent_events.append(ev)

    def log_event(self, text: str, kind: str = INFO) -> None:
        ev = Event(time.monotonic(), text, kind)
        self.query_one(EventLog).add(ev)
        self.recent_events.append(ev)

    def _refresh(self) -> None:
        if self._exiting:
            return
        b = self.backend
        frames = b.pop_frames()
        for f in frames:
            self.history.add(f)
        self.show(frames[-1] if frames else self.latest, events=b.pop_events())
        now = time.monotonic()
        if self._kill_deadline is not None and now > self._kill_deadline:
            self._kill_deadline = None
            self.query_one(ModeBanner).set_prompt(None)
            self.log_event("kill not confirmed: cancelled")
        self._automation(now)
        if self._quit_future is not None and self._quit_future.done():
            self._finish_quit()
        elif b.stopped.is_set() and not self._stopped_logged:
            self._stopped_logged = True
            self.log_event("the ground station stopped", WARN)

    def _automation(self, now: float) -> None:
        f, b = self.latest, self.backend
        if self.opts.takeoff and not self._auto_takeoff_done and b.running and f.connected and f.mode == "idle":
            self._auto_takeoff_done = True
            self.action_takeoff()
        if (self.opts.duration_s is not None and self._took_off_at is not None and not self._auto_land_done
                and now - self._took_off_at >= self.opts.duration_s and f.flying):
            self._auto_land_done = True
            self.log_event(f"duration {self.opts.duration_s:.0f} s over: landing", CMD)
            b.land()

    def _freeze_heap(self) -> None:
        gc.freeze()

    def _hand_tick(self) -> None:
        self.hand.tick()

    # ---- keys ---------------------------------------------------------------------------------
    def _need_backend(self) -> bool:
        if self.backend is None or not self.backend.running:
            err = self.backend.start_error if self.backend is not None else None
            self.log_event(f"no ground station running{': ' + err if err else ''}", WARN)
            return False
        return True

    def action_takeoff(self) -> None:
        if not self._need_backend():
            return
        if self.latest.flying:
            self.log_event(f"take-off: already flying ({self.latest.mode})", WARN)
            return
        self._took_off_at = time.monotonic()
        self._auto_land_done = False
        self.backend.takeoff()

    def action_land(self) -> None:
        if self._need_backend():
            self.backend.land()

    def action_hold(self) -> None:
        if self._need_backend():
            self.backend.hold()

    def action_toggle_admittance(self) -> None:
        if self._need_backend():
            self.backend.set_admittance_enabled(not self.latest.admittance_enabled)

    def action_edit(self) -> None:
        cfg = self.backend.cfg if self.backend is not None else None
        if cfg is None:
            self.log_event("no configuration to edit", WARN)
            return
        self.query_one(ParamEditor).open(edit.current_text(cfg))

    def on_param_editor_submitted(self, message: ParamEditor.Submitted) -> None:
        editor = self.query_one(ParamEditor)
        try:
            new, changed = edit.parse(self.backend.cfg, message.text)
        except ConfigError as exc:
            editor.message(str(exc), error=True)
            self.log_event(f"edit rejected: {exc}", WARN)
            return
        if not changed:
            editor.message("no change")
            return
        if not self.backend.apply_config(new, changed):
            editor.message("no ground station running: nothing changed", error=True)
            return
        editor.close()

    def on_param_editor_closed(self, message: ParamEditor.Closed) -> None:
        self.set_focus(None)

    def action_kill(self) -> None:
        self._kill_deadline = time.monotonic() + KILL_CONFIRM_S
        self.query_one(ModeBanner).set_prompt(f"KILL? press y ({KILL_CONFIRM_S:.0f} s)")
        self.log_event(f"kill requested: press y within {KILL_CONFIRM_S:.0f} s to disarm", WARN)

    def action_confirm_kill(self) -> None:
        if self._kill_deadline is None or time.monotonic() > self._kill_deadline:
            return
        self._kill_deadline = None
        self.query_one(ModeBanner).set_prompt(None)
        if self._need_backend():
            self.backend.kill()

    def action_cancel(self) -> None:
        if self._kill_deadline is not None:
            self._kill_deadline = None
            self.query_one(ModeBanner).set_prompt(None)
            self.log_event("kill cancelled")

    def action_push(self, key: str) -> None:
        if self.hand is not None:
            self.hand.press(key)

    def action_screenshot(self) -> None:
        path = self.save_screenshot(path=str(Path(self.backend.cfg.log.dir) if self.backend else "."))
        self.log_event(f"screenshot: {path}")

    async def action_quit(self) -> None:
        """Quit; if the vehicle is flying (or armed) land first and wait for the disarm."""
        b = self.backend
        if self._quit_future is not None:
            self.log_event("still landing before exit (k y kills)", WARN)
            return
        if b is not None and b.running and not self._quit_anyway and (self.latest.flying or self.latest.armed):
            self.log_event("quit: landing first, exiting after touchdown and disarm", CMD)
            self.query_one(ModeBanner).set_prompt("quit: landing…")
            self._quit_future = b.land()
            return
        self._exit_now()

    def _exit_now(self) -> None:
        self._exiting = True
        self.exit(self.exit_code)

    def _finish_quit(self) -> None:
        fut, self._quit_future = self._quit_future, None
        self.query_one(ModeBanner).set_prompt(None)
        ok = not fut.cancelled() and fut.exception() is None and fut.result() is not False
        if ok:
            self._exit_now()
        else:
            self._quit_anyway = True
            self.log_event("landing not confirmed: q again exits anyway, k y kills", WARN)


def _land_before_exit(backend: RuntimeThread) -> bool:
    """The safety net when the UI ends while the vehicle flies (a crash, a closed terminal)."""
    f = backend.latest
    if not backend.running or f is None or not (f.flying or f.armed):
        return True
    print("groundstation tui: the vehicle is flying: landing before exit", file=sys.stderr, flush=True)
    fut = backend.land()
    try:
        return bool(fut.result(EXIT_LAND_TIMEOUT_S))
    except Exception as exc:  # noqa: BLE001
        print(f"groundstation tui: landing not confirmed: {exc}", file=sys.stderr, flush=True)
        return False


def make_app(cfg: Config, opts: TuiOptions) -> GroundStationApp:
    backend = RuntimeThread(cfg, flight_runtime(cfg, opts.link, opts.vehicle_url, opts.mocap, opts.log_stem))
    hand = Hand(parse_address(opts.hand_address), opts.hand_force_n) if opts.hand_address else None
    return GroundStationApp(backend, opts, hand)


async def run(cfg: Config, opts: TuiOptions) -> int:
    """Run the TUI in the current event loop (the runtime gets its own thread); the exit code."""
    app = make_app(cfg, opts)
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    app.backend.start()
    code = 1
    try:
        result = await app.run_async()
        code = result if isinstance(result, int) else app.exit_code
        if app.backend.start_error:
            print(f"groundstation tui: {app.backend.start_error}", file=sys.stderr)
            code = 1
    finally:
        loop = asyncio.get_running_loop()
        if not await loop.run_in_executor(None, _land_before_exit, app.backend):
            code = 1
        if app.hand is not None:
            app.hand.close()
        await loop.run_in_executor(None, app.backend.stop)
    return code


def main(cfg: Config, opts: TuiOptions, sim: bool = False, scenario: str | None = None,
         sim_config: str | None = None) -> int:
    """`groundstation tui`: with `sim`, start the simulated vehicle first (like the demo) and stop it after."""
    if not sim:
        if scenario:
            raise ConfigError("--scenario needs --sim (it pushes the simulated vehicle)")
        return asyncio.run(run(cfg, opts))
    from groundstation import demo
    from groundstation.tui import simproc

    path = demo.scenario_path(scenario) if scenario else None
    out = Path(cfg.log.dir) / time.strftime("tui-%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    kind = (opts.mocap or "sim").partition(":")[0]
    if kind not in ("sim", "vehicle"):
        raise ConfigError(f"--mocap {opts.mocap!r} with --sim: sim or vehicle (`groundstation demo --mocap` serves the others)")
    proc = simproc.start(out, path, cfg.vehicle.sysid, opts.vehicle_url, sim_config,
                         signing_key=getattr(cfg.link, "signing_key_file", None) or None)
    try:
        mocap = opts.mocap if opts.mocap and ":" in opts.mocap else f"{kind}:{proc.mocap.split(':', 1)[1]}"
        cfg = cfg.replace("log", dir=str(out))
        opts = TuiOptions(**{**opts.__dict__, "vehicle_url": proc.vehicle_url, "mocap": mocap,
                             "hand_address": proc.hand, "log_stem": opts.log_stem or "flight",
                             "subtitle": f"sim, scenario {path.stem if path else 'none'}"})
        code = asyncio.run(run(cfg, opts))
    finally:
        proc.stop()
    print(f"groundstation tui: logs in {out}", file=sys.stderr)
    return code
