"""The daemon's control socket: the operator's screens (`groundstation tui`) as its clients.

A Unix stream socket, mode 0600, beside the flight log (`<stem>.sock`), speaking one JSON object per
line both ways (docs/control_socket.md). The daemon pushes every client the same status frames
(`PUBLISH_HZ`, serialised once per publish, not per client), the events and the acks of commands;
one client at a time holds the controls, the others only watch. A kill also comes as a datagram on
a second socket (`<stem>.kill`, mode 0600), so it is acted on as soon as the event loop sees it,
whatever waits in the stream; it comes over the stream too (the only path through ssh forwarding),
where a kill line is handled before the other lines read with it.

Nothing a client does can stop the loop: writes never block (a client with `WRITE_HIGH_WATER_BYTES`
unsent gets no status frames until it catches up, and is cut off at `WRITE_LIMIT_BYTES`); a
controller that goes away, or says nothing for `CONTROLLER_SILENCE_S`, leaves every flying vehicle
holding where it is, and the controls free for the next client.

Only the standard library and the frame format at import: the TUI imports the protocol's names
from here without the daemon's stack.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import os
import re
import secrets
import socket
import struct
import time
from collections import deque
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

from groundstation.config import ConfigError
from groundstation.tui.frame import Frame, frame_from_runtime

if TYPE_CHECKING:
    from groundstation.commands import FleetCommands
    from groundstation.fleet import Fleet

PROTOCOL = 1
PUBLISH_HZ = 20.0
HISTORY_S = 16.0  # of |f̂| per vehicle, for a screen that attaches (its plot shows 15 s)
RECENT_EVENTS = 200  # replayed to a screen that attaches
SETPOINT_RATE_WINDOW_S = 1.0
# A slow client's backlog is bounded on both sides of the kernel, so what it shows is never more than
# ~2 s old: SO_SNDBUF (the kernel doubles it) and, above that, the transport's buffer.
CLIENT_SNDBUF_BYTES = 32 * 1024
WRITE_HIGH_WATER_BYTES = 32 * 1024  # ~25 status frames of one vehicle
WRITE_LIMIT_BYTES = 1024 * 1024
MAX_LINE_BYTES = 64 * 1024
CONTROLLER_SILENCE_S = 5.0  # a client sends at least a ping a second
SUN_PATH_MAX = 107  # bytes of a Unix socket path on Linux (108 with the NUL)
WARN, INFO, CMD, ACK = "warning", "info", "command", "ack"  # event kinds
FRAME_FIELDS = tuple(f.name for f in dataclasses.fields(Frame))
_VEHICLE_PREFIX = re.compile(r"^v\d+: ")
LONG_COMMANDS = ("takeoff", "land", "kill", "resume")  # ack at once, done when over
VEHICLE_COMMANDS = ("hold", "admittance", "edit")  # one vehicle: "vehicle" is its index in fleet order


def default_path(log_dir: str | Path, stem: str) -> Path:
    """Beside the flight log `<log_dir>/<stem>.csv`."""
    return Path(log_dir) / f"{stem}.sock"


def kill_path(path: str | Path) -> Path:
    return Path(path).with_suffix(".kill")


def classify(text: str) -> str:
    """The kind of a flight event, for the screens' colours."""
    text = _VEHICLE_PREFIX.sub("", text)
    if text.startswith("operator: "):
        return CMD
    low = text.lower()
    if any(w in low for w in ("fail", "refused", "not ", "error", "kill", "lost", "no mocap", "timeout")):
        return WARN
    return CMD if text.startswith("control: ") else INFO


def encode(msg: dict) -> bytes:
    return (json.dumps(msg, separators=(",", ":")) + "\n").encode()


class ControlServer:
    """Serves `fleet` on `path`; `commands` carries out the controller's commands; `stop()` ends the
    daemon (the `shutdown` command: it lands first, as on SIGINT)."""

    def __init__(self, fleet: "Fleet", commands: "FleetCommands", path: str | Path, stop: Callable[[], None],
                 stop_on_quit: bool = False, hand: str | None = None, subtitle: str = ""):
        self.fleet = fleet
        self.commands = commands
        self.path = Path(path)
        self.kill_path = kill_path(self.path)
        self._stop = stop
        self._about = {"stop_on_quit": stop_on_quit, "hand": hand, "subtitle": subtitle}
        self.t0 = time.monotonic()
        self.clients: set[_Client] = set()
        self.controller: _Client | None = None
        self._recent: deque[bytes] = deque(maxlen=RECENT_EVENTS)
        n = self.vehicle_count()
        self._history: list[deque[list]] = [deque() for _ in range(n)]
        self._sp_windows: list[deque[tuple[float, int]]] = [deque() for _ in range(n)]
        self._kills: deque[tuple[str, Any]] = deque(maxlen=32)  # (token, id) of kills acted on
        self._server: asyncio.AbstractServer | None = None
        self._kill_sock: socket.socket | None = None
        self._tasks: list[asyncio.Task] = []
        self._closing = False

    # ---- lifecycle --------------------------------------------------------------------------
    async def start(self) -> None:
        for p in (self.path, self.kill_path):
            _claim(p)
        loop = asyncio.get_running_loop()
        old = os.umask(0o177)  # the sockets are born 0600: no window in which another user could connect
        try:
            self._server = await loop.create_unix_server(lambda: _Client(self), str(self.path))
            self._kill_sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            self._kill_sock.bind(str(self.kill_path))
        finally:
            os.umask(old)
        self._kill_sock.setblocking(False)
        loop.add_reader(self._kill_sock.fileno(), self._on_kill_datagrams)
        self._tap_links()
        self._tasks = [asyncio.create_task(self._publish()), asyncio.create_task(self._watch_controller())]

    async def close(self, why: str) -> None:
        tasks = list(self._tasks)
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        bye = encode({"type": "bye", "why": why})
        self._closing = True
        for client in list(self.clients):
            client.send(bye)
            client.close()
        if self._kill_sock is not None:
            asyncio.get_running_loop().remove_reader(self._kill_sock.fileno())
            self._kill_sock.close()
        if self._server is not None:
            self._server.close()
        for p in (self.path, self.kill_path):
            try:
                p.unlink()
            except FileNotFoundError:
                pass

    # ---- what every client gets -------------------------------------------------------------
    def event(self, t: float, text: str) -> None:
        """A flight event (the runtimes' `on_event`)."""
        self._broadcast_event(t, text, classify(text))

    def warn(self, text: str) -> None:
        """A warning for the screens only (a refused command, ...): not a flight event."""
        self._broadcast_event(time.monotonic(), text, WARN)

    # ---- what the screens see of the fleet: its runtimes here (workers.py: other processes') ---
    def vehicle_count(self) -> int:
        return len(self.fleet.runtimes)

    def vehicles(self) -> list[dict]:
        """The hello's list: each vehicle's sysid, body and flight log, in fleet order."""
        return [{"sysid": rt.cfg.vehicle.sysid, "body": rt.cfg.mocap.body_name,
                 "log": str(rt.log.path) if rt.log is not None else None} for rt in self.fleet.runtimes]

    def frames(self, now: float) -> list[Frame]:
        return [frame_from_runtime(rt, now, self._setpoint_rate(i, rt, now)) for i, rt in enumerate(self.fleet.runtimes)]

    def _flight_event(self, text: str) -> None:
        """Into every vehicle's loop events: the flight logs, and so every screen."""
        now = time.monotonic()
        for rt in self.fleet.runtimes:
            rt.loop.events.append((now, text))

    def _tap_links(self) -> None:
        for i, rt in enumerate(self.fleet.runtimes):
            self._tap_link(rt, self._prefix(i))

    def _broadcast_event(self, t: float, text: str, kind: str) -> None:
        line = encode({"type": "event", "t": t, "text": text, "kind": kind})
        self._recent.append(line)
        for client in list(self.clients):
            client.send(line)

    def _prefix(self, index: int) -> str:
        return f"v{self.fleet.runtimes[index].cfg.vehicle.sysid}: " if self.vehicle_count() > 1 else ""

    def _tap_link(self, rt: Any, prefix: str) -> None:
        """The vehicle's COMMAND_ACKs and STATUSTEXTs as events (after any observer already there)."""
        previous = getattr(rt.link, "on_message", None)

        def on_message(msg: Any) -> None:
            if previous is not None:
                previous(msg)
            kind = msg.get_type()
            if kind == "COMMAND_ACK":
                ok = msg.result == 0
                self._broadcast_event(time.monotonic(), f"{prefix}ack {_command_name(msg.command)}: "
                                      f"{_result_name(msg.result)}", ACK if ok else WARN)
            elif kind == "STATUSTEXT":
                text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode(errors="replace")
                self._broadcast_event(time.monotonic(), f"{prefix}vehicle: {text.rstrip(chr(0))}",
                                      WARN if msg.severity <= 4 else INFO)

        if hasattr(rt.link, "on_message"):
            rt.link.on_message = on_message

    async def _publish(self) -> None:
        period = 1.0 / PUBLISH_HZ
        loop = asyncio.get_running_loop()
        due = loop.time()
        while True:
            # on a schedule, so that the work and a busy loop do not add up into a slower rate; after a
            # stall longer than a period it starts afresh rather than catch up in a burst
            due = max(due + period, loop.time())
            await asyncio.sleep(due - loop.time())
            if not self.clients:
                continue  # headless costs nothing
            try:
                line = self._status_line(time.monotonic())
            except Exception as exc:  # noqa: BLE001 - a bad frame must never stop the publisher
                self.warn(f"status: {type(exc).__name__}: {exc}")
                await asyncio.sleep(1.0)
                continue
            for client in list(self.clients):
                client.send(line, droppable=True)

    def _status_line(self, now: float) -> bytes:
        frames = []
        for i, f in enumerate(self.frames(now)):
            history = self._history[i]
            history.append([f.t, *f.f_hat, f.f_hat_norm, f.interacting])
            while history[0][0] < now - HISTORY_S:
                history.popleft()
            frames.append({name: getattr(f, name) for name in FRAME_FIELDS})
        return encode({"type": "status", "frames": frames})

    def _setpoint_rate(self, index: int, rt: Any, now: float) -> float:
        sent = rt.link.status.counters.get("setpoints_sent", 0)
        w = self._sp_windows[index]
        w.append((now, sent))
        while len(w) > 2 and now - w[0][0] > SETPOINT_RATE_WINDOW_S:
            w.popleft()
        if len(w) < 2 or w[-1][0] <= w[0][0]:
            return 0.0
        return (w[-1][1] - w[0][1]) / (w[-1][0] - w[0][0])

    # ---- clients ----------------------------------------------------------------------------
    def hello(self, client: "_Client", msg: dict) -> None:
        refused = None
        if msg.get("role") == "control":
            if self.controller is None:
                self._grant(client)
            else:
                refused = f"refused: the controls are held by {self.controller.who}; attached as a viewer"
        client.role = client.role or "view"
        client.send(encode({
            "type": "hello", "protocol": PROTOCOL, "role": client.role, "refused": refused,
            "t": time.monotonic(), "t0": self.t0, "pid": os.getpid(), "status_hz": PUBLISH_HZ,
            "vehicles": self.vehicles(),
            "kill_socket": str(self.kill_path), "kill_token": client.token, **self._about,
        }))
        client.send(encode({"type": "history", "samples": [list(h) for h in self._history]}))
        for line in self._recent:
            client.send(line)
        self.clients.add(client)
        if client.role == "control":
            self._flight_event(f"control: {client.who} holds the controls")
        elif refused:
            self.warn(f"{client.who}: {refused}")
        else:
            self._broadcast_event(time.monotonic(), f"{client.who} watching", INFO)

    def _grant(self, client: "_Client") -> None:
        self.controller = client
        client.role = "control"
        client.token = secrets.token_hex(16)

    def gone(self, client: "_Client", why: str) -> None:
        if client not in self.clients or self._closing:
            return  # it never said hello, or the daemon is ending
        self.clients.discard(client)
        if client.status_dropped:
            self._broadcast_event(time.monotonic(), f"{client.who} left: {client.status_dropped} status frames "
                                  "were not sent to it (it read too slowly)", INFO)
        if client is not self.controller:
            return
        self.controller = None
        what = "let go of the controls" if client.detached else f"lost ({why})"
        flying = self.commands.hold_all()
        self._flight_event(f"control: {client.who} {what}: {f'{flying} flying, holding' if flying else 'nothing flies'}")

    async def _watch_controller(self) -> None:
        while True:
            await asyncio.sleep(1.0)
            c = self.controller
            if c is not None and time.monotonic() - c.last_rx > CONTROLLER_SILENCE_S:
                c.abort(f"silent for {time.monotonic() - c.last_rx:.1f} s")

    # ---- commands ---------------------------------------------------------------------------
    def command(self, client: "_Client", msg: dict) -> None:
        cmd, cid = msg.get("cmd"), msg.get("id")

        def ack(ok: bool, error: str | None = None) -> None:
            client.send(encode({"type": "ack", "id": cid, "cmd": cmd, "ok": ok, "error": error}))

        def done(ok: bool, text: str | None = None) -> None:
            client.send(encode({"type": "done", "id": cid, "cmd": cmd, "ok": ok, "text": text}))

        if cmd == "control":
            if self.controller is None:
                self._grant(client)
                ack(True)
                client.send(encode({"type": "role", "role": "control", "kill_token": client.token}))
                self._flight_event(f"control: {client.who} holds the controls")
            else:
                ack(False, f"refused: the controls are held by {self.controller.who}")
            return
        if cmd == "detach":
            client.detached = True
            ack(True)
            return
        if client is not self.controller:
            holder = self.controller.who if self.controller is not None else "nobody (c takes them)"
            ack(False, f"refused: view only, the controls are held by {holder}")
            return
        if cmd == "kill":
            self._kill(client, cid)
            return
        if cmd in LONG_COMMANDS:
            ack(True)
            self._spawn(getattr(self.commands, cmd)(), done)
        elif cmd in VEHICLE_COMMANDS:
            index = msg.get("vehicle", 0)
            if not isinstance(index, int) or not 0 <= index < self.vehicle_count():
                ack(False, f"no vehicle {index!r} (0..{self.vehicle_count() - 1})")
                return
            try:
                if cmd == "hold":
                    changed = self.commands.hold(index)
                elif cmd == "admittance":
                    changed = self.commands.set_admittance_enabled(index, bool(msg.get("enabled")))
                else:
                    changed = self.commands.edit(index, str(msg.get("text", "")))
            except ConfigError as exc:
                ack(False, str(exc))
                return
            if asyncio.iscoroutine(changed):  # another process's vehicle (workers.py): its answer decides
                self._spawn_vehicle_command(changed, ack, done)
                return
            ack(True)
            done(True, None if changed is None or changed else "no change")  # hold, admittance: None
        elif cmd == "shutdown":
            client.detached = True  # it leaves next, and nothing is left flying for it
            ack(True)
            self._flight_event(f"control: {client.who}: shut down (landing first)")
            self._stop()
            done(True)
        else:
            ack(False, f"unknown command {cmd!r}")

    def _kill(self, client: "_Client", cid: Any, via: str = "stream") -> None:
        key = (client.token, cid)
        if key in self._kills:
            return  # the same kill by the other path: already acting on it
        self._kills.append(key)
        client.send(encode({"type": "ack", "id": cid, "cmd": "kill", "ok": True, "error": None, "via": via}))

        def done(ok: bool, text: str | None = None) -> None:
            client.send(encode({"type": "done", "id": cid, "cmd": "kill", "ok": ok, "text": text}))

        self._spawn(self.commands.kill(), done)

    def _on_kill_datagrams(self) -> None:
        while True:
            try:
                data = self._kill_sock.recv(4096)
            except (BlockingIOError, InterruptedError):
                return
            c = self.controller
            try:
                msg = json.loads(data)
                token, cid = msg["token"], msg.get("id")
            except (ValueError, KeyError, TypeError):
                self.warn("kill socket: a malformed datagram, ignored")
                continue
            if c is None or not secrets.compare_digest(str(token), c.token or ""):
                self.warn("kill socket: a datagram from no controller, ignored")
                continue
            self._kill(c, cid, via="datagram")

    def _spawn_vehicle_command(self, coro, ack, done) -> None:
        async def run() -> None:
            try:
                ok, text = await coro
            except Exception as exc:  # noqa: BLE001 - reported to the client, never fatal
                ok, text = False, f"{type(exc).__name__}: {exc}"
            ack(ok, None if ok else text)
            if ok:
                done(True, text)

        task = asyncio.ensure_future(run())
        self._tasks.append(task)
        task.add_done_callback(lambda t: self._tasks.remove(t) if t in self._tasks else None)

    def _spawn(self, coro, done: Callable[[bool, str | None], None]) -> None:
        async def run() -> None:
            try:
                ok = await coro
            except Exception as exc:  # noqa: BLE001 - reported to the client, never fatal
                done(False, f"{type(exc).__name__}: {exc}")
                return
            done(bool(ok))

        task = asyncio.ensure_future(run())
        self._tasks.append(task)
        task.add_done_callback(lambda t: self._tasks.remove(t) if t in self._tasks else None)


class _Client(asyncio.Protocol):
    def __init__(self, server: ControlServer):
        self.server = server
        self.transport: asyncio.Transport | None = None
        self.role: str | None = None  # None until its hello
        self.token: str | None = None  # a controller's: it signs its kill datagrams
        self.detached = False  # said goodbye ("leave flying") rather than vanished
        self.last_rx = time.monotonic()
        self.status_dropped = 0
        self.who = "a client"
        self._buf = b""
        self._why: str | None = None  # why the daemon cut it off, if it did

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport
        sock = transport.get_extra_info("socket")
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, CLIENT_SNDBUF_BYTES)
        pid, uid, _ = struct.unpack("3i", sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, 12))
        self.who = f"pid {pid} (since {time.strftime('%H:%M:%S')})"
        if uid not in (os.getuid(), 0):  # the socket is 0600; this is belt and braces
            self.abort(f"uid {uid} is not the daemon's user")

    def data_received(self, data: bytes) -> None:
        self.last_rx = time.monotonic()
        self._buf += data
        *lines, self._buf = self._buf.split(b"\n")
        if len(self._buf) > MAX_LINE_BYTES:
            self.abort(f"a line longer than {MAX_LINE_BYTES} bytes")
            return
        msgs = []
        for line in lines:
            if not line.strip():
                continue
            try:
                msg = json.loads(line)
                if not isinstance(msg, dict):
                    raise ValueError("not an object")
            except ValueError as exc:
                self.send(encode({"type": "error", "error": f"bad line: {exc}"}))
                continue
            msgs.append(msg)
        msgs.sort(key=lambda m: m.get("cmd") != "kill")  # a kill first, whatever came before it
        for msg in msgs:
            kind = msg.get("type")
            if kind == "hello" and self.role is None:
                self.server.hello(self, msg)
            elif self.role is None:
                self.send(encode({"type": "error", "error": "say hello first"}))
            elif kind == "cmd":
                self.server.command(self, msg)
            elif kind != "ping":
                self.send(encode({"type": "error", "error": f"unknown message type {kind!r}"}))

    def connection_lost(self, exc: Exception | None) -> None:
        self.server.gone(self, self._why or "connection closed")

    def send(self, line: bytes, droppable: bool = False) -> None:
        t = self.transport
        if t is None or t.is_closing():
            return
        unsent = t.get_write_buffer_size()
        if droppable and unsent > WRITE_HIGH_WATER_BYTES:
            self.status_dropped += 1  # a slow screen misses frames; the loop never waits for it
            return
        if unsent > WRITE_LIMIT_BYTES:
            self.abort(f"too slow: {unsent} bytes unread")
            return
        t.write(line)

    def abort(self, why: str) -> None:
        self._why = why
        if self.transport is not None:
            self.transport.abort()

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()


def _claim(path: Path) -> None:
    """Make `path` free for a socket: refuse one a live daemon serves, remove a stale one."""
    if len(os.fsencode(str(path))) > SUN_PATH_MAX:
        raise ConfigError(f"control socket path {str(path)!r} is longer than {SUN_PATH_MAX} bytes: "
                          "--control a shorter one")
    if not path.exists() and not path.is_symlink():
        return
    kind = socket.SOCK_DGRAM if path.suffix == ".kill" else socket.SOCK_STREAM
    with socket.socket(socket.AF_UNIX, kind) as probe:
        try:
            probe.connect(str(path))
        except (ConnectionRefusedError, FileNotFoundError):
            path.unlink(missing_ok=True)  # a daemon that was killed left it
            return
        except OSError as exc:
            raise ConfigError(f"control socket {path}: {exc}") from None
    raise ConfigError(f"control socket {path}: another ground station serves it")


_COMMANDS = {400: "arm/disarm", 176: "set mode", 21: "land", 511: "message interval", 512: "request message",
             520: "capabilities"}
_RESULTS = {0: "accepted", 1: "temporarily rejected", 2: "denied", 3: "unsupported", 4: "failed", 5: "in progress",
            6: "cancelled"}


def _command_name(cmd: int) -> str:
    return _COMMANDS.get(cmd, f"command {cmd}")


def _result_name(result: int) -> str:
    return _RESULTS.get(result, f"result {result}")
