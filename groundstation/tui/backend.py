"""The ground station behind the screen: a client of the daemon's control socket.

The daemon owns the vehicles (`groundstation daemon`, its `control_socket.ControlServer`; the
protocol is docs/control_socket.md). `DaemonClient` connects, says hello (asking for the controls,
or only to watch), and its reader thread turns what the daemon pushes into what the UI thread pops:
frame sets (one `Frame` per vehicle, in fleet order) and `Event`s (flight events, the acks of
commands). Commands return a `concurrent.futures.Future` of a `Reply`, resolved by the daemon's
`done` (or a refusing `ack`). A kill goes as a datagram straight to the daemon's kill socket and
over the stream as well.

Times are the daemon's monotonic clock (frames, events); `clock()` is that clock here, so the
screen is right over ssh forwarding too, where the two machines' clocks differ.
"""

from __future__ import annotations

import concurrent.futures
import itertools
import json
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from groundstation.control_socket import ACK, CMD, INFO, WARN, encode
from groundstation.tui.frame import Frame, Sample

__all__ = ["ACK", "CMD", "INFO", "WARN", "DaemonClient", "Event", "Reply", "find_live"]

CONNECT_TIMEOUT_S = 5.0
PING_EVERY_S = 1.0  # the daemon lets a controller go after control_socket.CONTROLLER_SILENCE_S of silence
IO_TIMEOUT_S = 2.0


@dataclass(frozen=True)
class Event:
    t: float  # the daemon's monotonic clock
    text: str
    kind: str = INFO  # info | command | ack | warning


@dataclass(frozen=True)
class Reply:
    ok: bool
    text: str | None = None  # why not, or a remark ("no change")


@dataclass(frozen=True)
class Vehicle:
    sysid: int
    body: str
    log: str | None  # its flight log (CSV), as the daemon names it


class DaemonClient:
    def __init__(self, path: str | Path, role: str = "control"):
        self.path = Path(path)
        self.asked_role = role
        self.frames: deque[tuple[Frame, ...]] = deque(maxlen=256)  # reader thread appends, UI thread pops
        self.events: deque[Event] = deque(maxlen=2000)
        self.latest: tuple[Frame, ...] | None = None
        self.history: list[list[Sample]] = []  # each vehicle's recent |f̂| when attaching (the plot's)
        self.vehicles: list[Vehicle] = []
        self.role: str | None = None  # "control" or "view", as the daemon granted
        self.refused: str | None = None  # why the controls were not granted
        self.about: dict[str, Any] = {}  # the daemon's hello
        self.stopped = threading.Event()
        self.stop_reason: str | None = None
        self.kill_sent_t: float | None = None  # time.monotonic() here as the last kill left
        self._kill_token: str | None = None
        self._offset_s = 0.0  # the daemon's monotonic clock minus ours
        self._sock: socket.socket | None = None
        self._dgram = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        self._pending: dict[int, concurrent.futures.Future] = {}
        self._buf = b""
        self._last_ping = 0.0
        self._thread: threading.Thread | None = None

    # ---- lifecycle --------------------------------------------------------------------------
    def connect(self, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
        """Connect (retrying while the socket is not there yet), hello, and start reading.
        ConnectionError with one line if no ground station answers."""
        deadline = time.monotonic() + timeout_s
        while True:
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                sock.connect(str(self.path))
                break
            except (FileNotFoundError, ConnectionRefusedError) as exc:
                sock.close()
                if time.monotonic() > deadline:
                    raise ConnectionError(f"no ground station at {self.path}: {exc.strerror}") from None
                time.sleep(0.05)
        sock.settimeout(IO_TIMEOUT_S)
        self._sock = sock
        self._write({"type": "hello", "role": self.asked_role})
        # the server sends hello, then the history (one line of ~20 kB, which may come in a later read
        # than the hello): both are taken here, so a screen made right after connect() has its plot
        hello, rest = None, []
        while hello is None or not any(m.get("type") == "history" for m in rest):
            if time.monotonic() > deadline + IO_TIMEOUT_S:
                what = "hello" if hello is None else "history"
                raise ConnectionError(f"{self.path}: no {what} from the ground station")
            msgs = self._read()
            if hello is None:
                for i, msg in enumerate(msgs):
                    if msg.get("type") == "hello":
                        hello, rest = msg, msgs[i + 1:]  # what came with it: the history, recent events
                        break
            else:
                rest.extend(msgs)
        self._on_hello(hello)
        for msg in rest:
            self._dispatch(msg)
        self._thread = threading.Thread(target=self._reader, name="groundstation-client", daemon=True)
        self._thread.start()

    def close(self) -> None:
        if self._sock is not None:
            try:
                self._sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        if self._thread is not None:
            self._thread.join(IO_TIMEOUT_S + 1.0)
        if self._sock is not None:
            self._sock.close()
        self._dgram.close()

    @property
    def running(self) -> bool:
        return self._sock is not None and not self.stopped.is_set()

    @property
    def publish_hz(self) -> float:
        return float(self.about.get("status_hz", 20.0))

    def clock(self) -> float:
        """Now on the daemon's monotonic clock (the clock of its frames and events)."""
        return time.monotonic() + self._offset_s

    # ---- reading (reader thread) ------------------------------------------------------------
    def _read(self) -> list[dict]:
        try:
            data = self._sock.recv(65536)
        except TimeoutError:
            return []
        if not data:
            raise EOFError
        self._buf += data
        *lines, self._buf = self._buf.split(b"\n")
        return [json.loads(line) for line in lines if line.strip()]

    def _reader(self) -> None:
        try:
            while True:
                for msg in self._read():
                    self._dispatch(msg)
        except (EOFError, OSError, ValueError) as exc:
            if self.stop_reason is None:
                self.stop_reason = "connection closed" if isinstance(exc, (EOFError, OSError)) else f"bad line: {exc}"
        finally:
            self.stopped.set()
            for fut in list(self._pending.values()):
                if not fut.done():
                    fut.set_result(Reply(False, self.stop_reason))

    def _on_hello(self, msg: dict) -> None:
        self.about = msg
        self._offset_s = float(msg["t"]) - time.monotonic()
        self.role, self.refused = msg["role"], msg.get("refused")
        self._kill_token = msg.get("kill_token")
        self.vehicles = [Vehicle(int(v["sysid"]), str(v["body"]), v.get("log")) for v in msg["vehicles"]]
        if self.refused:
            self.events.append(Event(self.clock(), self.refused, WARN))

    def _dispatch(self, msg: dict) -> None:
        kind = msg.get("type")
        if kind == "status":
            frames = tuple(Frame.from_dict(d) for d in msg["frames"])
            self.latest = frames
            self.frames.append(frames)
        elif kind == "event":
            self.events.append(Event(float(msg["t"]), str(msg["text"]), str(msg.get("kind", INFO))))
        elif kind == "ack":
            self._on_ack(msg)
        elif kind == "done":
            if not msg["ok"]:
                self.events.append(Event(self.clock(), f"{msg['cmd']}: not done{_colon(msg.get('text'))}", WARN))
            self._resolve(msg.get("id"), Reply(bool(msg["ok"]), msg.get("text")))
        elif kind == "history":
            self.history = [[Sample(t, (fx, fy, fz), n, bool(i)) for t, fx, fy, fz, n, i in v] for v in msg["samples"]]
        elif kind == "role":
            self.role, self._kill_token = msg["role"], msg.get("kill_token")
            self.events.append(Event(self.clock(), "you hold the controls", CMD))
        elif kind == "bye":
            self.stop_reason = str(msg.get("why") or "it ended")
        elif kind == "error":
            self.events.append(Event(self.clock(), f"ground station: {msg.get('error')}", WARN))

    def _on_ack(self, msg: dict) -> None:
        cmd = msg.get("cmd")
        if msg["ok"]:
            via = f" ({msg['via']})" if msg.get("via") else ""
            self.events.append(Event(self.clock(), f"ack {cmd}: accepted by the ground station{via}", ACK))
        else:
            self.events.append(Event(self.clock(), f"{cmd}: {msg.get('error')}", WARN))
            self._resolve(msg.get("id"), Reply(False, msg.get("error")))

    def _resolve(self, cid: Any, reply: Reply) -> None:
        fut = self._pending.pop(cid, None)
        if fut is not None and not fut.done():
            fut.set_result(reply)

    # ---- commands (UI thread) ---------------------------------------------------------------
    def _write(self, msg: dict) -> None:
        with self._lock:
            self._sock.sendall(encode(msg))

    def _command(self, cmd: str, **kw: Any) -> concurrent.futures.Future:
        fut: concurrent.futures.Future = concurrent.futures.Future()
        if not self.running:
            fut.set_result(Reply(False, self.stop_reason or "not connected"))
            return fut
        cid = next(self._ids)
        self._pending[cid] = fut
        try:
            self._write({"type": "cmd", "id": cid, "cmd": cmd, **kw})
        except OSError as exc:
            self._resolve(cid, Reply(False, f"not sent: {exc}"))
        return fut

    def takeoff(self) -> concurrent.futures.Future:
        return self._command("takeoff")

    def land(self) -> concurrent.futures.Future:
        return self._command("land")

    def resume(self) -> concurrent.futures.Future:
        return self._command("resume")

    def hold(self, index: int = 0) -> concurrent.futures.Future:
        return self._command("hold", vehicle=index)

    def set_admittance_enabled(self, enabled: bool, index: int = 0) -> concurrent.futures.Future:
        return self._command("admittance", vehicle=index, enabled=enabled)

    def edit(self, text: str, index: int = 0) -> concurrent.futures.Future:
        """An edit line (groundstation/tui/edit.py) for one vehicle; the daemon validates it."""
        return self._command("edit", vehicle=index, text=text)

    def take_control(self) -> concurrent.futures.Future:
        return self._command("control")

    def shutdown(self) -> concurrent.futures.Future:
        """End the daemon (it lands every vehicle first)."""
        return self._command("shutdown")

    def detach(self) -> None:
        """Leave, saying so: the daemon goes on flying (holding) and frees the controls."""
        if self.running:
            self._command("detach")

    def kill(self) -> concurrent.futures.Future:
        """Forced disarm of every vehicle: a datagram to the daemon's kill socket (handled as soon
        as its loop wakes, before anything queued on the stream), and the same over the stream
        (the only path when the kill socket is not on this machine, e.g. over ssh forwarding)."""
        fut: concurrent.futures.Future = concurrent.futures.Future()
        cid = next(self._ids)
        self._pending[cid] = fut
        self.kill_sent_t = time.monotonic()
        if self._kill_token:
            try:
                self._dgram.sendto(encode({"type": "kill", "token": self._kill_token, "id": cid}),
                                   self.about["kill_socket"])
            except OSError:
                pass
        try:
            self._write({"type": "cmd", "id": cid, "cmd": "kill"})
        except OSError as exc:
            self._resolve(cid, Reply(False, f"not sent: {exc}"))
        return fut

    def ping(self) -> None:
        """From the UI's refresh timer: a screen that stops refreshing stops pinging, and a
        controller that says nothing for long loses the controls (the vehicles hold)."""
        now = time.monotonic()
        if self.running and now - self._last_ping >= PING_EVERY_S:
            self._last_ping = now
            try:
                self._write({"type": "ping"})
            except OSError:
                pass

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


def find_live(log_dir: str | Path) -> Path:
    """The newest control socket under `log_dir` that a ground station answers on."""
    def mtime(p: Path) -> float:
        try:
            return p.stat().st_mtime
        except OSError:
            return 0.0

    for path in sorted(Path(log_dir).glob("**/*.sock"), key=mtime, reverse=True):
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as probe:
            try:
                probe.connect(str(path))
                return path
            except OSError:
                continue  # a daemon that was killed left it
    raise ConnectionError(f"no ground station answers under {log_dir}/ (its control socket, *.sock)")


def _colon(text: str | None) -> str:
    return f": {text}" if text else ""
