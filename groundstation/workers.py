"""`groundstation daemon --workers N`: a fleet's vehicles shared out over N ground-station processes.

One Python process holds a core at most; a fleet of 32 at 100 Hz needs both of a 2-core machine.
The daemon the user starts becomes a supervisor: it shards `[[vehicles]]` (contiguous runs, vehicles
on one shared link always together) over N worker processes, each a plain daemon (`daemon.run`) with
its own vehicles' links, estimators, flight logs (STEM-v<sysid>, as in one process) and
control socket (in a private folder), and is the one view of the whole fleet:

- status and event lines: each worker's stdout and stderr, line by line, go out on the supervisor's
  (never blocking it: lines.LineWriter);
- the control socket (`groundstation tui --attach`): the supervisor's ControlServer shows every
  worker's frames in fleet order and forwards the commands, fleet-wide ones to every worker and a
  vehicle's to the worker that flies it (the supervisor holds every worker's controls);
- signals: SIGINT / SIGTERM / SIGUSR1 / SIGUSR2 go on to every worker (which lands, kills,
  resumes); the workers run in their own sessions, so a terminal's Ctrl-C reaches them once, by
  the supervisor, and they get SIGINT (and land) should the supervisor itself die.
- the mocap stream: a real system serves every worker as it serves any client (NatNet multicast:
  each worker joins; unicast NatNet, QTM RT, libmotioncapture: each worker its own client). The
  simulated stream goes to one address: the supervisor receives it there and relays each body's
  datagram to the worker flying it (`MocapRelay`), with its own arrival time appended, so that the
  tick latency still starts at the first socket.

A worker that dies (SIGKILL, a crash) is reported in one line and on the screens; its vehicles then
get no setpoints, so their own offboard-loss failsafe (PX4's COM_OF_LOSS_T) lands them, and the
other workers fly on. The supervisor ends when every worker has; its exit code is 1 if one died.
"""

from __future__ import annotations

import asyncio
import ctypes
import dataclasses
import os
import pickle
import signal
import socket
import sys
import tempfile
import time
from pathlib import Path

from groundstation import daemon, rxtime
from groundstation.config import Config
from groundstation.control_socket import ControlServer, classify, default_path
from groundstation.flightlog import FlightLog
from groundstation.lines import LineWriter
from groundstation.mocap.base import split_address
from groundstation.mocap.sim import HEADER, RELAY_MAGIC, RELAY_TRAILER
from groundstation.tui.backend import DaemonClient, Reply
from groundstation.tui.frame import Frame

CONNECT_TIMEOUT_S = 60.0  # a worker's imports and sockets on a busy machine
PING_S = 0.5
POLL_S = 0.05
PR_SET_PDEATHSIG = 1


def shards(cfg: Config, workers: int) -> list[list[int]]:
    """The [[vehicles]] indices of each worker: at most `workers` contiguous runs of about equal size;
    vehicles that share a link url are never split (one process owns a connection)."""
    urls = [entry.url or cfg.link.url for entry in cfg.vehicles]
    out: list[list[int]] = [[] for _ in range(workers)]
    k = 0
    for i, url in enumerate(urls):
        if url not in urls[:i]:  # a vehicle on a link already placed goes where that link went
            k = i * workers // len(urls)
        else:
            k = next(j for j, shard in enumerate(out) if any(urls[m] == url for m in shard))
        out[k].append(i)
    return [shard for shard in out if shard]


class MocapRelay:
    """The simulated mocap stream's address, for workers: each datagram goes on to the worker that
    flies its body (unknown or malformed ones to the first, which counts them as it would), with
    the kernel's receive time of this socket appended (mocap.sim.RELAY_TRAILER)."""

    def __init__(self, address: str, routes: dict[str, tuple[str, int]], fallback: tuple[str, int]):
        self.bind = split_address(address, "0.0.0.0")
        self.routes = {name.encode(): addr for name, addr in routes.items()}
        self.fallback = fallback
        self.dead: set[tuple[str, int]] = set()
        self.relayed = 0
        self._sock: socket.socket | None = None
        self._out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._out.setblocking(False)

    def start(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        rxtime.enable(sock)
        sock.bind(self.bind)
        sock.setblocking(False)
        self._sock = sock
        asyncio.get_running_loop().add_reader(sock.fileno(), self._on_readable)

    def close(self) -> None:
        if self._sock is not None:
            asyncio.get_running_loop().remove_reader(self._sock.fileno())
            self._sock.close()
            self._sock = None
        self._out.close()

    def _on_readable(self) -> None:
        for _ in range(512):
            try:
                data, ancdata, _, _ = self._sock.recvmsg(2048, rxtime.ANCILLARY_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            arrival = rxtime.arrival_unix_s(ancdata, time.time())
            to = self.fallback
            if len(data) >= HEADER.size:
                name_len = int.from_bytes(data[6:8], "little")
                to = self.routes.get(data[HEADER.size:HEADER.size + name_len], self.fallback)
            if to in self.dead:
                continue
            try:
                self._out.sendto(data + RELAY_TRAILER.pack(RELAY_MAGIC, arrival), to)
                self.relayed += 1
            except OSError:
                pass


class _WorkerClient(DaemonClient):
    """The supervisor's connection to a worker's control socket: its frames and flight events;
    replies resolve the commands' futures without becoming events of their own."""

    def _on_ack(self, msg: dict) -> None:
        if not msg["ok"]:
            self._resolve(msg.get("id"), Reply(False, msg.get("error")))

    def _dispatch(self, msg: dict) -> None:
        kind = msg.get("type")
        if kind == "done":
            self._resolve(msg.get("id"), Reply(bool(msg["ok"]), msg.get("text")))
        elif kind == "role":
            self.role, self._kill_token = msg["role"], msg.get("kill_token")
        else:
            super()._dispatch(msg)


@dataclasses.dataclass
class Worker:
    number: int  # 1-based
    indices: list[int]  # its [[vehicles]] entries
    sysids: list[int]
    socket_path: Path
    proc: asyncio.subprocess.Process | None = None
    client: _WorkerClient | None = None
    died: str = ""  # why, once it died
    frames: tuple = ()

    @property
    def label(self) -> str:
        v = self.sysids
        return f"worker {self.number} (pid {self.proc.pid if self.proc else '?'}, vehicles v{v[0]}" + (
            f"-v{v[-1]})" if len(v) > 1 else ")")


class _Commands:
    """FleetCommands' interface over the workers' control sockets."""

    def __init__(self, workers: list[Worker]):
        self.workers = workers

    def _live(self) -> list[Worker]:
        return [w for w in self.workers if not w.died and w.client is not None and w.client.running]

    async def _all(self, name: str) -> bool:
        futures = [asyncio.wrap_future(getattr(w.client, name)()) for w in self._live()]
        replies = await asyncio.gather(*futures)
        return bool(replies) and all(r.ok for r in replies)

    async def takeoff(self) -> bool:
        return await self._all("takeoff")

    async def land(self) -> bool:
        return await self._all("land")

    async def resume(self) -> bool:
        return await self._all("resume")

    async def kill(self) -> bool:
        return await self._all("kill")

    def hold_all(self) -> int:
        flying = 0
        for w in self._live():
            for i, f in enumerate(w.frames):
                w.client.hold(i)
                flying += f.flying
        return flying

    def _route(self, index: int) -> tuple[Worker, int]:
        for w in self.workers:
            if index < len(w.indices):
                return w, index
            index -= len(w.indices)
        raise IndexError(index)

    async def _one(self, index: int, name: str, *args) -> tuple[bool, str | None]:
        w, local = self._route(index)
        if w.died or w.client is None:
            return False, f"{w.label} is gone"
        reply = await asyncio.wrap_future(getattr(w.client, name)(*args, local) if args else getattr(w.client, name)(local))
        return reply.ok, reply.text

    def hold(self, index: int):
        return self._one(index, "hold")

    def set_admittance_enabled(self, index: int, enabled: bool):
        return self._one(index, "set_admittance_enabled", enabled)

    def edit(self, index: int, text: str):
        return self._one(index, "edit", text)


class _FleetServer(ControlServer):
    """The supervisor's control socket: the workers' vehicles in fleet order."""

    def __init__(self, workers: list[Worker], *args, **kwargs):
        self.workers = workers
        super().__init__(None, _Commands(workers), *args, **kwargs)

    def vehicle_count(self) -> int:
        return sum(len(w.indices) for w in self.workers)

    def vehicles(self) -> list[dict]:
        out = []
        for w in self.workers:
            listed = w.client.vehicles if w.client is not None else []
            out += [{"sysid": v.sysid, "body": v.body, "log": v.log} for v in listed] or [
                {"sysid": s, "body": "", "log": None} for s in w.sysids]
        return out

    def frames(self, now: float) -> list[Frame]:
        out = []
        for w in self.workers:
            if w.client is not None and w.client.latest is not None and not w.died:
                w.frames = w.client.latest
            frames = w.frames or tuple(Frame(t=now, sysid=s) for s in w.sysids)
            if w.died:
                frames = tuple(f.replace(connected=False, failsafe_reason=f"{w.label} died: left to the vehicle's "
                                         "offboard-loss failsafe") for f in frames)
            out += frames
        return out

    def _flight_event(self, text: str) -> None:
        self._broadcast_event(time.monotonic(), text, classify(text))

    def _tap_links(self) -> None:
        pass  # each worker's server already turns its vehicles' acks and texts into events


async def supervise(cfg: Config, opts, out: LineWriter, err: LineWriter) -> int:
    """Run the fleet of `cfg` over opts.workers processes until they have all ended; the exit code."""
    from groundstation.mocap.factory import _kind
    from groundstation.tui.simproc import free_udp_port

    def say(text: str) -> None:
        err.line(f"[{time.strftime('%H:%M:%S')}] {text}")

    stem = opts.log_stem or FlightLog.default_stem()
    private = Path(tempfile.mkdtemp(prefix="gs-workers-"))
    workers = []
    for k, indices in enumerate(shards(cfg, opts.workers), 1):
        workers.append(Worker(k, indices, [cfg.vehicles[i].sysid for i in indices], private / f"w{k}.sock"))
    kind, address = _kind(cfg, opts.mocap)
    relay = None
    specs = [opts.mocap] * len(workers)
    if kind == "sim":
        ports = [free_udp_port() for _ in workers]
        specs = [f"sim:127.0.0.1:{p}" for p in ports]
        routes = {cfg.vehicles[i].body_name: ("127.0.0.1", p) for w, p in zip(workers, ports) for i in w.indices}
        relay = MocapRelay(address, routes, ("127.0.0.1", ports[0]))
        relay.start()
    pumps = []
    try:
        for w, spec in zip(workers, specs):
            shard = dataclasses.replace(cfg, vehicles=tuple(cfg.vehicles[i] for i in w.indices))
            wopts = dataclasses.replace(opts, workers=1, worker_of=len(cfg.vehicles), mocap=spec, log_stem=stem,
                                        control_path=str(w.socket_path), mocap_relayed=relay is not None,
                                        stop_on_quit=False, hand_address=None)
            w.proc = await asyncio.create_subprocess_exec(
                sys.executable, "-m", "groundstation.workers", stdin=asyncio.subprocess.PIPE,
                stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE, start_new_session=True,
                preexec_fn=_land_if_orphaned)
            w.proc.stdin.write(pickle.dumps((shard, wopts)))
            w.proc.stdin.close()
            pumps += [asyncio.create_task(_pump(w.proc.stdout, out)), asyncio.create_task(_pump(w.proc.stderr, err))]
        say(f"{len(workers)} worker processes: " + ", ".join(w.label for w in workers)
            + (f"; the mocap stream at {address} relayed to each" if relay else ""))
        return await _watch(cfg, opts, stem, workers, relay, say)
    finally:
        for task in pumps:
            task.cancel()
        if relay is not None:
            relay.close()
        for w in workers:
            if w.proc is not None and w.proc.returncode is None:
                w.proc.kill()
            if w.client is not None:
                w.client.close()
        for p in private.glob("*"):
            p.unlink(missing_ok=True)
        private.rmdir()


async def _watch(cfg, opts, stem, workers, relay, say) -> int:
    server = _FleetServer(workers, opts.control_path or default_path(cfg.log.dir, stem), lambda: forward(signal.SIGINT),
                          opts.stop_on_quit, opts.hand_address, opts.subtitle)
    signals = {"count": 0}

    def forward(sig: int) -> None:
        for w in workers:
            if w.proc is not None and w.proc.returncode is None:
                w.proc.send_signal(sig)

    def on_signal(signame: str) -> None:
        signals["count"] += 1
        if signals["count"] == 1:
            say(f"{signame}: landing (press Ctrl-C again to KILL)")
        forward(signal.SIGINT)

    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, on_signal, sig.name)
    for sig in (signal.SIGUSR1, signal.SIGUSR2):
        loop.add_signal_handler(sig, forward, sig)
    connect = [asyncio.create_task(_connect(w)) for w in workers]
    started = False
    code = 0
    try:
        last_ping = 0.0
        while any(w.proc.returncode is None for w in workers):
            await asyncio.sleep(POLL_S)
            if not started and all(w.client is not None or w.proc.returncode is not None for w in workers):
                await server.start()
                started = True
                say(f"control socket: {server.path} (groundstation tui --attach {server.path})")
            now = time.monotonic()
            for w in workers:
                if w.client is not None and not w.died:
                    while w.client.events:
                        ev = w.client.events.popleft()
                        server._broadcast_event(ev.t, ev.text, ev.kind)
                    if now - last_ping >= PING_S:
                        w.client.ping()
                if w.proc.returncode is not None and not w.died and w.proc.returncode < 0:
                    w.died = f"killed by {signal.Signals(-w.proc.returncode).name}"
                    line = (f"{w.label} died ({w.died}): its vehicles get no more setpoints and land by their own "
                            "offboard-loss failsafe (COM_OF_LOSS_T); the other workers fly on")
                    say(line)
                    server.warn(line)
                    if relay is not None:
                        relay.dead |= {relay.routes[cfg.vehicles[i].body_name.encode()] for i in w.indices}
                    code = 1
            if now - last_ping >= PING_S:
                last_ping = now
        for w in workers:
            if not w.died and w.proc.returncode:
                code = max(code, w.proc.returncode)
    finally:
        for task in connect:
            task.cancel()
        daemon.closing(loop)
        if started:
            await server.close("every worker ended")
    return code


async def _connect(w: Worker) -> None:
    client = _WorkerClient(w.socket_path, role="control")
    while w.proc.returncode is None:
        try:
            await asyncio.to_thread(client.connect, 1.0)
            w.client = client
            return
        except ConnectionError:
            await asyncio.sleep(0.2)


async def _pump(stream: asyncio.StreamReader, out: LineWriter) -> None:
    while True:
        line = await stream.readline()
        if not line:
            return
        out.line(line.decode(errors="replace").rstrip("\n"))


def _land_if_orphaned() -> None:
    """In the worker, before it runs: SIGINT (land) when the supervisor dies (Linux)."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGINT))
    except (OSError, AttributeError):
        pass


def main() -> int:
    """A worker: the daemon for the shard of the fleet pickled on stdin (its config, its options)."""
    cfg, opts = pickle.load(sys.stdin.buffer)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    return asyncio.run(daemon.run(cfg, opts))


if __name__ == "__main__":
    sys.exit(main())
