"""`groundstation tui`: the operator's screen and keyboard, a client of the flying daemon.

The daemon (`groundstation daemon`, here usually the TUI's own child: `daemonproc`) owns the
vehicles and serves its control socket; this app is a `DaemonClient` of it (`backend.py`): it reads
the frames the daemon pushes (20 Hz), redraws at `refresh_hz` (≥ 10 Hz), and sends the operator's
commands. Whatever happens to the screen, the control loop is in another process: a TUI
that dies leaves the vehicle holding under the daemon, and `groundstation tui --attach` takes over.

Keys (in the footer): t arm + take off, l land, h hold, a admittance on/off, e edit
M/D/K/threshold/dwell, k then y (within 2 s) KILL, r resume after a link loss, q quit (flying: l
lands first, f leaves it flying under the daemon, Esc stays), c take the controls (a viewer, once
they are free); with a hand port (`--sim`): arrows / PgUp / PgDn push the simulated vehicle while held.

With several vehicles a table of all of them sits on top and its cursor row (1-9, [ ], or ↑ ↓
without a hand port) selects the one the detailed view shows. Take-off, land, kill and resume act
on ALL vehicles (a kill switch must stop everything); hold, admittance on/off, the edit line and the
push keys act on the selected one (its hand port is the first one's + k − 1).
"""

from __future__ import annotations

import asyncio
import dataclasses
import sys
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from textual.app import App, ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal
from textual.widgets import DataTable, Footer

from groundstation.config import Config, ConfigError
from groundstation.tui import edit
from groundstation.tui.backend import CMD, INFO, WARN, DaemonClient, Event, Reply, find_live
from groundstation.tui.frame import Frame, History
from groundstation.tui.hand import KEYS as HAND_KEYS
from groundstation.tui.hand import SEND_HZ, Hand, parse_address
from groundstation.tui.widgets import (EventLog, ForceBar, ForcePlot, ModeBanner, ParamEditor, ParamsPanel,
                                       StatePanel, VehiclePanel)
from groundstation.tui.widgets.fleet import FleetTable

if TYPE_CHECKING:
    from groundstation.tui import daemonproc

REFRESH_HZ = 10.0
PLOT_EVERY = 1  # redraw the plot (the costliest widget) on every PLOT_EVERY-th refresh
KILL_CONFIRM_S = 2.0
PLOT_SPAN_S = 15.0
STOP_TIMEOUT_S = 45.0  # a daemon told to stop lands first
QUIT_PROMPT = "QUIT? l land f fly Esc"


@dataclass
class TuiOptions:
    vehicle_url: str | None = None
    link: str = "mavlink"
    mocap: str | None = None
    hand_force_n: float = 1.5
    refresh_hz: float = REFRESH_HZ
    vehicles: int | None = None  # `--vehicles N`: fly N vehicles numbered 1..N (Config.with_fleet)
    attach: str | None = None  # `--attach [SOCKET]`: "" is the newest live one under [log] dir
    view: bool = False  # `--view`: watch only, never take the controls


# actions on every vehicle of a fleet ("all" in the footer); the others act on the selected vehicle
FLEET_WIDE = ("takeoff", "land", "kill", "resume")
SELECT_KEYS = 9
FLEET_PLOT_MIN_ROWS = 5
FOOTER_SELECT_MIN_WIDTH = 92  # the fleet's footer with the push keys and "1-9 vehicle"
# rows below the fleet table at their smallest: top 3, bar 2, plot 5, state 4, params 2, log 3, footer 1
DETAIL_MIN_ROWS = 3 + 2 + FLEET_PLOT_MIN_ROWS + 4 + 2 + 3 + 1


class GroundStationApp(App):
    """On a connected `DaemonClient`; with `backend=None` the app only shows what `show()` /
    `show_fleet()` is given (snapshot tests, screenshots), and `vehicles` is how many rows the fleet
    table has (1: no table). `quit_how` says how it ended: "stopped" (the daemon too), "left flying",
    "detached" (nothing flew, the daemon is not the TUI's to stop), "viewer"."""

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
        Binding("f", "leave_flying", "leave flying", show=False),  # the quit prompt's
        Binding("c", "take_control", "take controls"),  # a viewer's, once nobody holds them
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

    def __init__(self, backend: DaemonClient | None = None, opts: TuiOptions | None = None,
                 hand: Hand | None = None, t0: float | None = None, vehicles: int | None = None):
        super().__init__()
        self.backend = backend
        self.opts = opts or TuiOptions()
        self.hand = hand
        self.hand_base = hand.address if hand is not None else None  # vehicle k: this port + k − 1
        # the log's times: seconds since the daemon started (the same on every screen, any attach)
        self.t0 = (backend.about["t0"] if backend is not None else time.monotonic()) if t0 is None else t0
        known = backend.vehicles if backend is not None else []
        self.count = len(known) if backend is not None else (vehicles or 1)
        self.fleet = self.count > 1
        self.frames: tuple[Frame, ...] = tuple(
            Frame(t=self.t0, sysid=v.sysid, body=v.body) for v in known) or tuple(
            Frame(t=self.t0, sysid=i + 1) for i in range(self.count))
        self.histories = [History(PLOT_SPAN_S) for _ in range(self.count)]
        for history, samples in zip(self.histories, backend.history if backend is not None else []):
            history.extend(samples)  # what the daemon kept: the plot goes on where the last screen left it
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
        self._quit_prompt = False
        self._quit_future = None  # the landing before exit
        self._role = backend.role if backend is not None else None
        self.quit_how: str | None = None
        self._set_subtitle()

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
        if action == "take_control":
            return self._role == "view"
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

    def _now(self) -> float:
        """The daemon's clock (its frames' and events' times)."""
        return self.backend.clock() if self.backend is not None else time.monotonic()

    def _set_subtitle(self) -> None:
        b = self.backend
        parts = [b.about.get("subtitle") or "", "VIEW ONLY" if self._role == "view" else ""] if b else []
        self.sub_title = ", ".join(p for p in parts if p)

    def log_event(self, text: str, kind: str = INFO) -> None:
        ev = Event(self._now(), text, kind)
        self.query_one(EventLog).add(ev)
        self.recent_events.append(ev)

    def _refresh(self) -> None:
        if self._exiting:
            return
        b = self.backend
        b.ping()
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
        if b.role != self._role:
            self._role = b.role
            self._set_subtitle()
            self.screen.refresh_bindings()
        if self._quit_future is not None and self._quit_future.done():
            self._finish_quit()
        elif b.stopped.is_set() and not self._stopped_logged:
            self._stopped_logged = True
            self.log_event(f"the ground station stopped: {b.stop_reason}", WARN)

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

    def _hand_tick(self) -> None:
        self.hand.tick()

    # ---- keys ---------------------------------------------------------------------------------
    def _need_backend(self) -> bool:
        """The controls are this screen's (else a line in the log saying why not)."""
        b = self.backend
        if b is None or not b.running:
            why = b.stop_reason if b is not None else None
            self.log_event(f"no ground station{': ' + why if why else ''}", WARN)
            return False
        if b.role != "control":
            self.log_event("view only: another screen holds the controls (c takes them once they are free)", WARN)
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
        self.backend.takeoff()

    def action_land(self, scope: str = "") -> None:
        if self._quit_prompt:
            self._quit_landing()
        elif self._need_backend():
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

    def action_take_control(self) -> None:
        if self.backend is not None and self.backend.running:
            self.backend.take_control()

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

    def action_edit(self) -> None:
        if not self._need_backend():
            return
        f = self.frames[self.selected]
        self._edit_index = self.selected
        text = edit.current_text(f.mass, f.damping, f.stiffness, f.threshold, f.dwell)  # the values in force
        self.query_one(ParamEditor).open(text, f"v{f.sysid} {f.body}" if self.fleet else None)

    def on_param_editor_submitted(self, message: ParamEditor.Submitted) -> None:
        """The daemon checks the line (the config's validation, `ControlLoop.retune`: validation, then the near-hover analysis)
        and answers; the line stays open until it does."""
        fut = self.backend.edit(message.text, self._edit_index)
        asyncio.ensure_future(self._edit_answer(asyncio.wrap_future(fut)))

    async def _edit_answer(self, answer: asyncio.Future) -> None:
        reply: Reply = await answer
        editor = self.query_one(ParamEditor)
        if not reply.ok:
            editor.message(reply.text or "refused", error=True)
        elif reply.text:
            editor.message(reply.text)  # "no change"
        else:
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
        elif self._quit_prompt:
            self._quit_prompt = False
            self.query_one(ModeBanner).set_prompt(None)
            self.log_event("quit cancelled")

    def action_push(self, key: str) -> None:
        if self.hand is not None:
            self.hand.press(key)

    def action_screenshot(self) -> None:
        path = self.save_screenshot(path=str(self.backend.path.parent if self.backend else "."))
        self.log_event(f"screenshot: {path}")

    async def action_quit(self) -> None:
        """Quit. A viewer just leaves. The controller, with something flying (or armed), is asked:
        l lands (then exits, stopping a daemon the TUI started), f leaves it flying under the
        daemon (holding), Esc stays. With nothing flying it exits, stopping a daemon the TUI started."""
        b = self.backend
        if self._quit_future is not None:
            self.log_event("still landing before exit (f leaves it flying, k y kills)", WARN)
            return
        if b is None or not b.running:
            self._exit_now("detached")
        elif b.role != "control":
            self._exit_now("viewer")
        elif self.any_flying or self.any_armed:
            self._quit_prompt = True
            self.query_one(ModeBanner).set_prompt(QUIT_PROMPT)
            self.log_event("quit: l lands first, f leaves it flying under the ground station (holding), "
                           "Esc stays", CMD)
        else:
            self._stop_or_detach()

    def _quit_landing(self) -> None:
        self._quit_prompt = False
        self.log_event("quit: landing first, exiting after touchdown and disarm", CMD)
        self.query_one(ModeBanner).set_prompt("quit: landing…")
        self._quit_future = self.backend.land()

    def action_leave_flying(self) -> None:
        if self._quit_prompt or self._quit_future is not None:
            self.backend.detach()
            self._exit_now("left flying")

    def _stop_or_detach(self) -> None:
        """Nothing flies: a daemon the TUI started for itself ends with it; another one stays."""
        if self.backend.about.get("stop_on_quit"):
            self.backend.shutdown()
            self._exit_now("stopped")
        else:
            self.backend.detach()
            self._exit_now("detached")

    def _exit_now(self, how: str) -> None:
        self.quit_how = how
        self._exiting = True
        self.exit(self.exit_code)

    def _finish_quit(self) -> None:
        fut, self._quit_future = self._quit_future, None
        self.query_one(ModeBanner).set_prompt(None)
        if fut.result().ok:
            self._stop_or_detach()
        else:
            self._quit_prompt = True
            self.query_one(ModeBanner).set_prompt(QUIT_PROMPT)
            self.log_event("landing not confirmed: l tries again, f leaves it to the ground station, k y kills", WARN)


def make_app(client: DaemonClient, opts: TuiOptions) -> GroundStationApp:
    """The app on a connected client (with the push keys when the daemon flies a simulated vehicle)."""
    hand_address = client.about.get("hand")
    hand = Hand(parse_address(hand_address), opts.hand_force_n) if hand_address else None
    return GroundStationApp(client, opts, hand)


def start_daemon(cfg: Config, opts: TuiOptions, sim: bool = False, scenario: str | None = None,
                 sim_config: str | None = None) -> "daemonproc.DaemonChild":
    """The daemon `groundstation tui` flies with, started as its child in its own session
    (`daemonproc`): with `sim` it starts the simulated vehicle(s) too (like the demo; their truth
    log and the flight log in `logs/tui-<time>/`); `opts.vehicles` N: vehicles numbered 1..N
    (`Config.with_fleet`), with `sim` all simulated by one `sim-vehicle --count N`. It waits on the
    ground for the operator, and ends when the TUI quits with nothing left flying."""
    from groundstation import demo
    from groundstation.control_socket import default_path
    from groundstation.daemon import DaemonOptions
    from groundstation.flightlog import FlightLog
    from groundstation.tui import daemonproc, simproc

    count, plan, subtitle = opts.vehicles, None, ""
    vehicle_url, mocap = opts.vehicle_url, opts.mocap
    if not sim:
        if scenario:
            raise ConfigError("--scenario needs --sim (it pushes the simulated vehicle)")
        if count is not None:
            cfg = cfg.with_fleet(count)
        if len(cfg.fleet()) > 1 and vehicle_url is not None:
            raise ConfigError(f"--vehicle {vehicle_url!r} names one vehicle's link; with several vehicles the "
                              "links are [link] url's port + k − 1 (or [[vehicles]] url)")
        out, stem = Path(cfg.log.dir), FlightLog.default_stem()
    else:
        count = len(cfg.fleet()) if count is None else count
        cfg.with_fleet(count)  # a bad count: the one-line error before anything starts
        path = demo.scenario_path(scenario) if scenario else None
        kind = (mocap or "sim").partition(":")[0]
        if kind not in ("sim", "vehicle"):
            raise ConfigError(f"--mocap {mocap!r} with --sim: sim or vehicle (`groundstation demo --mocap` serves the others)")
        out, stem = Path(cfg.log.dir) / time.strftime("tui-%Y%m%d-%H%M%S"), "flight"
        out.mkdir(parents=True, exist_ok=True)
        plan = simproc.plan(out, path, cfg.vehicle.sysid, vehicle_url, sim_config,
                            signing_key=getattr(cfg.link, "signing_key_file", None) or None, count=count)
        mocap = mocap if mocap and ":" in mocap else f"{kind}:{plan.mocap.split(':', 1)[1]}"
        cfg = cfg.replace("log", dir=str(out))
        vehicle_url = plan.vehicle_url
        if count > 1:  # the simulated fleet's numbering: sysid k, body quad<k>, ports + k − 1
            cfg = dataclasses.replace(cfg.replace("link", url=plan.vehicle_url), vehicles=()).with_fleet(count)
            vehicle_url = None
        subtitle = f"sim{f' ×{count}' if count > 1 else ''}, scenario {path.stem if path else 'none'}"
    dopts = DaemonOptions(vehicle_url=vehicle_url, link=opts.link, mocap=mocap, takeoff=False, log_stem=stem,
                          control_path=str(default_path(out, stem)), stop_on_quit=True,
                          hand_address=plan.hand if plan else None, subtitle=subtitle)
    return daemonproc.start(daemonproc.Job(cfg, dopts, plan), out / f"{stem}.daemon.txt")


async def session(path: Path, opts: TuiOptions, child: "daemonproc.DaemonChild | None" = None) -> int:
    """Attach to the ground station at `path` (`child`: the one `start_daemon` started, waited for)
    and run the TUI until it quits; then say where the ground station is if it goes on without it.
    The exit code."""
    loop = asyncio.get_running_loop()
    client = DaemonClient(path, "view" if opts.view else "control")
    try:
        if child is not None:
            await loop.run_in_executor(None, child.wait_ready)
        await loop.run_in_executor(None, client.connect)
    except (ConfigError, ConnectionError) as exc:
        if child is not None and child.proc.poll() is None:
            child.proc.terminate()  # nothing flies yet: it ends at once
        raise ConfigError(str(exc)) from None
    app = make_app(client, opts)
    try:
        await app.run_async()
    finally:
        flies_on = client.running and app.quit_how != "stopped"
        if app.hand is not None:
            app.hand.close()
        client.close()  # without a goodbye (the app failed): the daemon holds the vehicles
        if flies_on:
            print(f"groundstation tui: the ground station goes on (pid {client.about['pid']}); "
                  f"attach again: groundstation tui --attach {path}", file=sys.stderr)
    if app.quit_how == "stopped" and child is not None:
        if await loop.run_in_executor(None, child.wait, STOP_TIMEOUT_S) is None:
            print(f"groundstation tui: the ground station (pid {child.pid}) has not stopped after "
                  f"{STOP_TIMEOUT_S:.0f} s", file=sys.stderr)
            return 1
    return app.exit_code


def main(cfg: Config, opts: TuiOptions, sim: bool = False, scenario: str | None = None,
         sim_config: str | None = None) -> int:
    """`groundstation tui`: start a daemon (`start_daemon`) and attach to it, or with `opts.attach`
    attach to one that runs (`""`: the newest live control socket under [log] dir)."""
    if opts.attach is not None:
        if sim or scenario or opts.vehicle_url or opts.mocap or opts.vehicles is not None:
            raise ConfigError("--attach takes the ground station as it is: no --sim, --scenario, --vehicle, "
                              "--mocap or --vehicles")
        try:
            path = Path(opts.attach) if opts.attach else find_live(cfg.log.dir)
        except ConnectionError as exc:
            raise ConfigError(str(exc)) from None
        return asyncio.run(session(path, opts))
    child = start_daemon(cfg, opts, sim, scenario, sim_config)
    code = asyncio.run(session(child.path, opts, child))
    print(f"groundstation tui: logs in {child.path.parent}", file=sys.stderr)
    return code
