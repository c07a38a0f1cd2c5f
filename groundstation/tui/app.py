"""`groundstation tui`: the operator's screen and keyboard on the daemon's ground station.

The runtimes (one per vehicle, built by `groundstation.fleet.build` as the daemon builds them) run
on their own thread (`RuntimeThread`); this app reads the frames they publish at `PUBLISH_HZ` and
redraws at `refresh_hz` (≥ 10 Hz), and sends commands back through the runtimes' event loop. Keys
(in the footer): t arm + take off, l land, h hold, a admittance on/off, e edit M/D/K/threshold/dwell,
k then y (within 2 s) KILL, r resume after a link loss, q quit (lands first and waits for the
disarm); with a hand port (`--sim`): arrows / PgUp / PgDn push the simulated vehicle while held.

With several vehicles a table of all of them sits on top and its cursor row (1-9, [ ], or ↑ ↓
without a hand port) selects the one the detailed view shows. Take-off, land, kill and resume act
on ALL vehicles (a kill switch must stop everything); hold, admittance on/off, the edit line and the
push keys act on the selected one (its hand port is the first one's + k − 1).
"""

from __future__ import annotations

import asyncio
import dataclasses
import gc
import sys
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal
from textual.widgets import DataTable, Footer

from groundstation.config import Config, ConfigError
from groundstation.tui import edit
from groundstation.tui.backend import CMD, INFO, WARN, Event, RuntimeThread, fleet_factory
from groundstation.tui.frame import Frame, History
from groundstation.tui.hand import KEYS as HAND_KEYS
from groundstation.tui.hand import SEND_HZ, Hand, parse_address
from groundstation.tui.widgets import (EventLog, ForceBar, ForcePlot, ModeBanner, ParamEditor, ParamsPanel,
                                       StatePanel, VehiclePanel)
from groundstation.tui.widgets.fleet import FleetTable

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
    vehicles: int | None = None  # `--vehicles N`: fly N vehicles numbered 1..N (Config.with_fleet)


# actions on every vehicle of a fleet ("all" in the footer); the others act on the selected vehicle
FLEET_WIDE = ("takeoff", "land", "kill", "resume")
SELECT_KEYS = 9
FLEET_PLOT_MIN_ROWS = 5
FOOTER_SELECT_MIN_WIDTH = 92  # the fleet's footer with the push keys and "1-9 vehicle"
# rows below the fleet table at their smallest: top 3, bar 2, plot 5, state 4, params 2, log 3, footer 1
DETAIL_MIN_ROWS = 3 + 2 + FLEET_PLOT_MIN_ROWS + 4 + 2 + 3 + 1


class GroundStationApp(App):
    """With `backend=None` the app only shows what `show()` / `show_fleet()` is given (snapshot tests,
    screenshots); `vehicles` is then how many rows the fleet table has (1: no table)."""

    TITLE = "groundstation"
    ENABLE_COMMAND_PALETTE = False
    AUTO_FOCUS = None  # the keys belong to the app; only the edit line takes focus, while open
    CSS = """
    Screen { layout: vertical; }
    #top { height: 3; }
    Footer { height: 1; }
    """
    # one vehicle: "takeoff"; a fleet: "takeoff('all')" (the same action, labelled for the footer)
    BINDINGS = [
        Binding("t", "takeoff", "take off"),
        Binding("t", "takeoff('all')", "take off all"),
        Binding("l", "land", "land"),
        Binding("l", "land('all')", "land all"),
        Binding("h", "hold", "hold"),
        Binding("a", "toggle_admittance", "admit."),
        Binding("e", "edit", "edit"),
        Binding("k", "kill", "KILL"),
        Binding("k", "kill('all')", "KILL ALL"),
        Binding("r", "resume", "resume"),
        Binding("r", "resume('all')", "resume all"),
        Binding("y", "confirm_kill", "confirm", show=False),
        Binding("escape", "cancel", "cancel", show=False),
        Binding("1", "select(0, True)", "vehicle", key_display="1-9"),  # the footer's entry, if there is room
        *[Binding(str(i + 1), f"select({i})", "vehicle", show=False) for i in range(SELECT_KEYS)],
        Binding("left_square_bracket", "select_step(-1)", "previous", show=False),
        Binding("right_square_bracket", "select_step(1)", "next", show=False),
        Binding("q", "quit", "quit"),
        Binding("ctrl+s", "screenshot", "screenshot", show=False),
        Binding("up", "push('up')", "push", key_display="↑↓←→⇞⇟"),
        *[Binding(k, f"push('{k}')", "push", show=False) for k in HAND_KEYS if k != "up"],
        Binding("up", "select_step(-1)", "previous", show=False),  # without a hand port only
        Binding("down", "select_step(1)", "next", show=False),
    ]

    def __init__(self, backend: RuntimeThread | None = None, opts: TuiOptions | None = None,
                 hand: Hand | None = None, t0: float | None = None, vehicles: int | None = None):
        super().__init__()
        self.backend = backend
        self.opts = opts or TuiOptions()
        self.hand = hand
        self.hand_base = hand.address if hand is not None else None  # vehicle k: this port + k − 1
        self.t0 = time.monotonic() if t0 is None else t0
        cfgs = backend.cfgs if backend is not None else []
        self.count = len(cfgs) if backend is not None else (vehicles or 1)
        self.fleet = self.count > 1
        self.frames: tuple[Frame, ...] = tuple(
            Frame(t=self.t0, sysid=c.vehicle.sysid, body=c.mocap.body_name) for c in cfgs) or tuple(
            Frame(t=self.t0, sysid=i + 1) for i in range(self.count))
        self.histories = [History(PLOT_SPAN_S) for _ in range(self.count)]
        self.selected = 0  # the vehicle of the detailed view (the fleet table's cursor row)
        self.latest = self.frames[0] if self.fleet else Frame(t=self.t0)
        self._link_lost = False  # some vehicle waits for the operator's go-ahead (r)
        self._edit_index = 0  # the vehicle the open edit line changes
        self.table: FleetTable | None = None  # the fleet table (several vehicles only)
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

    @property
    def history(self) -> History:
        """The f̂ history of the selected vehicle (the one the plot shows)."""
        return self.histories[self.selected]

    # ---- layout -----------------------------------------------------------------------------
    def compose(self) -> ComposeResult:
        if self.fleet:
            self.table = FleetTable(self.count, initial=self.frames, id="fleet")
            yield self.table
        with Horizontal(id="top"):
            banner = ModeBanner(id="mode")
            banner.show_vehicle = self.fleet  # which vehicle the detailed view shows
            yield banner
            yield VehiclePanel(id="vehicle")
        yield ForceBar(id="forcebar")
        plot = ForcePlot(self.history, id="plot")
        if self.fleet:
            plot.styles.min_height = FLEET_PLOT_MIN_ROWS  # the table takes its place on a small terminal
        yield plot
        yield StatePanel(id="state")
        yield ParamsPanel(id="params")
        log = EventLog(t0=self.t0, id="log")
        log.can_focus = False  # arrows and PgUp/PgDn are the hand, not scrolling
        yield log
        yield ParamEditor(id="editor")
        yield Footer(compact=self.fleet)

    def on_mount(self) -> None:
        self.call_after_refresh(self.screen.refresh_bindings)  # nothing takes focus: show the footer anyway
        if self.fleet:
            self._fit_table()
            self.log_event(f"{self.count} vehicles: t l k r act on ALL of them; h a e and the push keys on "
                           "the selected one (1-9, [ ])", CMD)
        if self.backend is not None:
            self.set_interval(1.0 / self.opts.refresh_hz, self._refresh)
        if self.fleet and self.backend is not None:  # the table at the publish rate, the rest at refresh_hz
            self.set_interval(1.0 / self.backend.publish_hz, self._refresh_table)
        if self.hand is not None:
            self.set_interval(1.0 / SEND_HZ, self._hand_tick)
        if self.backend is not None:
            self.set_timer(1.0, self._freeze_heap)
            self.set_interval(GC_FREEZE_EVERY_S, self._freeze_heap)

    def on_resize(self, event) -> None:
        if self.fleet:
            self._fit_table()
            self.screen.refresh_bindings()

    def _fit_table(self) -> None:
        """As many table rows as leave the detailed view its minimum (all at 80×24 for 3 vehicles)."""
        self.table.fit(self.size.height - DETAIL_MIN_ROWS - 1)

    def check_action(self, action: str, parameters: tuple) -> bool | None:
        if action == "push" and self.hand is None:
            return False  # no hand port: the keys are not shown and do nothing
        if action in FLEET_WIDE and (parameters == ("all",)) != self.fleet:
            return False  # the other label of the same key
        if action == "resume" and not self._link_lost:
            return False  # shown (and active) only while a vehicle waits for the go-ahead
        if action in ("select", "select_step"):
            if not self.fleet:
                return False
            if action == "select" and parameters and parameters[0] >= self.count:
                return False
            if parameters[1:] == (True,) and self.hand is not None and self.size.width < FOOTER_SELECT_MIN_WIDTH:
                return False  # no room in the footer beside the push keys: the key still works (the next binding)
        return True

    # ---- what the screen shows --------------------------------------------------------------
    def show_fleet(self, frames: tuple[Frame, ...], events: list[Event] = ()) -> None:
        """Draw a frame set (one frame per vehicle, in fleet order): the table, and the selected
        vehicle in the detailed view."""
        self.frames = frames
        if self.fleet:
            self.table.show(frames)
        self.show(frames[self.selected], events=events)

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
        sets = b.pop_frames()
        for frames in sets:
            for history, f in zip(self.histories, frames):
                history.add(f)
        if sets:
            self.frames = sets[-1]
        self.show(self.frames[self.selected] if sets else self.latest, events=b.pop_events())
        link_lost = any(f.mode == "link-lost" for f in self.frames)
        if link_lost != self._link_lost:
            self._link_lost = link_lost
            self.screen.refresh_bindings()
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

    def _refresh_table(self) -> None:
        frames = self.backend.latest
        if not self._exiting and frames is not None and self.table.is_attached:
            self.table.show(frames)

    @property
    def any_flying(self) -> bool:
        return any(f.flying for f in self.frames) if self.fleet else self.latest.flying

    @property
    def any_armed(self) -> bool:
        return any(f.armed for f in self.frames) if self.fleet else self.latest.armed

    def _automation(self, now: float) -> None:
        b, frames = self.backend, (self.frames if self.fleet else (self.latest,))
        if (self.opts.takeoff and not self._auto_takeoff_done and b.running
                and all(f.connected and f.mode == "idle" for f in frames)):
            self._auto_takeoff_done = True
            self.action_takeoff()
        if (self.opts.duration_s is not None and self._took_off_at is not None and not self._auto_land_done
                and now - self._took_off_at >= self.opts.duration_s and self.any_flying):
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

    def action_takeoff(self, scope: str = "") -> None:
        if not self._need_backend():
            return
        if not self.fleet and self.latest.flying:
            self.log_event(f"take-off: already flying ({self.latest.mode})", WARN)
            return
        if self.fleet and all(f.flying for f in self.frames):
            self.log_event("take-off: every vehicle is already flying", WARN)
            return
        self._took_off_at = time.monotonic()
        self._auto_land_done = False
        self.backend.takeoff()

    def action_land(self, scope: str = "") -> None:
        if self._need_backend():
            self.backend.land()

    def action_resume(self, scope: str = "") -> None:
        if self._need_backend():
            self.backend.resume()

    def action_hold(self) -> None:
        if self._need_backend():
            self.backend.hold(self.selected)

    def action_toggle_admittance(self) -> None:
        if self._need_backend():
            self.backend.set_admittance_enabled(not self.latest.admittance_enabled, self.selected)

    # ---- the selected vehicle ---------------------------------------------------------------
    def action_select(self, index: int, footer: bool = False) -> None:
        if self.fleet:
            self.table.select(index)  # → on_data_table_row_highlighted

    def action_select_step(self, step: int) -> None:
        if self.fleet:
            self.table.select((self.selected + step) % self.count)

    def on_data_table_row_highlighted(self, message: DataTable.RowHighlighted) -> None:
        self._select(message.cursor_row)

    def _select(self, index: int) -> None:
        if not 0 <= index < self.count or index == self.selected:
            return
        editor = self.query_one(ParamEditor)
        if editor.is_open:
            editor.close()  # the line holds the previous vehicle's values
        self.selected = index
        if self.hand is not None:
            host, port = self.hand_base
            self.hand.retarget((host, port + index))  # lets go of the previous vehicle first
        plot = self.query_one(ForcePlot)
        plot.history = self.history
        plot.invalidate()
        self.show(self.frames[index])

    def _selected_cfg(self) -> Config | None:
        return self.backend.cfgs[self.selected] if self.backend is not None else None

    def action_edit(self) -> None:
        cfg = self._selected_cfg()
        if cfg is None:
            self.log_event("no configuration to edit", WARN)
            return
        f = self.frames[self.selected]
        self._edit_index = self.selected
        self.query_one(ParamEditor).open(edit.current_text(cfg), f"v{f.sysid} {f.body}" if self.fleet else None)

    def on_param_editor_submitted(self, message: ParamEditor.Submitted) -> None:
        editor = self.query_one(ParamEditor)
        index = self._edit_index
        try:
            new, changed = edit.parse(self.backend.cfgs[index], message.text)
        except ConfigError as exc:
            editor.message(str(exc), error=True)
            self.log_event(f"edit rejected: {exc}", WARN)
            return
        if not changed:
            editor.message("no change")
            return
        if not self.backend.apply_config(new, changed, index):
            editor.message("no ground station running: nothing changed", error=True)
            return
        editor.close()

    def on_param_editor_closed(self, message: ParamEditor.Closed) -> None:
        self.set_focus(None)

    def action_kill(self, scope: str = "") -> None:
        self._kill_deadline = time.monotonic() + KILL_CONFIRM_S
        what = "KILL ALL" if self.fleet else "KILL"
        self.query_one(ModeBanner).set_prompt(f"{what}? press y ({KILL_CONFIRM_S:.0f} s)")
        self.log_event(f"kill requested: press y within {KILL_CONFIRM_S:.0f} s to disarm"
                       f"{f' ALL {self.count} vehicles' if self.fleet else ''}", WARN)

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
        if b is not None and b.running and not self._quit_anyway and (self.any_flying or self.any_armed):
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
    """The safety net when the UI ends while a vehicle flies (a crash, a closed terminal)."""
    frames = backend.latest
    if not backend.running or frames is None or not any(f.flying or f.armed for f in frames):
        return True
    what = "the vehicle is" if len(frames) == 1 else "vehicles are"
    print(f"groundstation tui: {what} flying: landing before exit", file=sys.stderr, flush=True)
    fut = backend.land()
    try:
        return bool(fut.result(EXIT_LAND_TIMEOUT_S))
    except Exception as exc:  # noqa: BLE001
        print(f"groundstation tui: landing not confirmed: {exc}", file=sys.stderr, flush=True)
        return False


def make_app(cfg: Config, opts: TuiOptions) -> GroundStationApp:
    """The app on the runtimes of every vehicle `cfg` lists (`Config.fleet()`), not started."""
    if len(cfg.fleet()) > 1 and opts.vehicle_url is not None:
        raise ConfigError(f"--vehicle {opts.vehicle_url!r} names one vehicle's link; with several vehicles the "
                          "links are [link] url's port + k − 1 (or [[vehicles]] url)")
    backend = RuntimeThread(cfg, fleet_factory(cfg, opts.link, opts.vehicle_url, opts.mocap, opts.log_stem))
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
    """`groundstation tui`: with `sim`, start the simulated vehicle(s) first (like the demo) and stop
    them after; `opts.vehicles` N: fly N vehicles numbered 1..N (`Config.with_fleet`), with `sim`
    all simulated by one `sim-vehicle --count N`."""
    count = opts.vehicles
    if not sim:
        if scenario:
            raise ConfigError("--scenario needs --sim (it pushes the simulated vehicle)")
        if count is not None:
            cfg = cfg.with_fleet(count)
        return asyncio.run(run(cfg, opts))
    from groundstation import demo
    from groundstation.tui import simproc

    count = len(cfg.fleet()) if count is None else count
    cfg.with_fleet(count)  # a bad count: the one-line error before anything starts
    path = demo.scenario_path(scenario) if scenario else None
    out = Path(cfg.log.dir) / time.strftime("tui-%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    kind = (opts.mocap or "sim").partition(":")[0]
    if kind not in ("sim", "vehicle"):
        raise ConfigError(f"--mocap {opts.mocap!r} with --sim: sim or vehicle (`groundstation demo --mocap` serves the others)")
    proc = simproc.start(out, path, cfg.vehicle.sysid, opts.vehicle_url, sim_config,
                         signing_key=getattr(cfg.link, "signing_key_file", None) or None, count=count)
    try:
        mocap = opts.mocap if opts.mocap and ":" in opts.mocap else f"{kind}:{proc.mocap.split(':', 1)[1]}"
        cfg = cfg.replace("log", dir=str(out))
        vehicle_url = proc.vehicle_url
        if count > 1:  # the simulated fleet's numbering: sysid k, body quad<k>, ports + k − 1
            cfg = dataclasses.replace(cfg.replace("link", url=proc.vehicle_url), vehicles=()).with_fleet(count)
            vehicle_url = None
        opts = TuiOptions(**{**opts.__dict__, "vehicle_url": vehicle_url, "mocap": mocap,
                             "hand_address": proc.hand, "log_stem": opts.log_stem or "flight",
                             "subtitle": f"sim{f' ×{count}' if count > 1 else ''}, "
                                         f"scenario {path.stem if path else 'none'}"})
        code = asyncio.run(run(cfg, opts))
    finally:
        proc.stop()
    print(f"groundstation tui: logs in {out}", file=sys.stderr)
    return code
