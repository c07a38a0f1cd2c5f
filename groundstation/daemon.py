"""The headless offboard daemon: take off, hold with admittance armed, land on a signal; one
vehicle, or every vehicle of `[[vehicles]]` (`--vehicles N`) at once.

SIGINT / SIGTERM land first and then exit 0; a second SIGINT kills (forced disarm), and so does
SIGUSR2 at any time; SIGUSR1 is the operator's go-ahead after a link loss (resume). Once the flight
is over (landed, killed, its duration ended) SIGINT and SIGTERM are ignored while the daemon closes
its logs and sockets and exits: nothing is left for them to do.
With `json_status` it prints one status object per line, once a second, and a last one after
landing (so the last line says how it ended: disarmed). Neither the status lines
(stdout) nor the event lines (stderr) can block the control loop (`lines.LineWriter`).

It serves the control socket (`control_socket.ControlServer`, beside the flight log unless
`control_path` says where): the operator's screens attach there, see what it flies and, one at a
time, command it; the daemon never waits for them.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import sys
import time
from dataclasses import dataclass

from groundstation.commands import FleetCommands
from groundstation.config import Config
from groundstation.control_socket import ControlServer, default_path
from groundstation.fleet import Fleet, build
from groundstation.flightlog import FlightLog
from groundstation.host import request_cpu_latency, request_realtime
from groundstation.lines import LineWriter
from groundstation.runtime import FlightError


@dataclass
class DaemonOptions:
    vehicle_url: str | None = None
    link: str = "mavlink"
    mocap: str | None = None
    takeoff: bool = True
    duration_s: float | None = None
    json_status: bool = False
    log_stem: str | None = None
    control_path: str | None = None  # the control socket (default: beside the flight log, <stem>.sock)
    # what the control socket tells the screens (the TUI's own daemon, `tui.daemonproc`):
    stop_on_quit: bool = False  # a screen that quits ends the daemon (after landing)
    hand_address: str | None = None  # a simulated vehicle's hand port (the push keys)
    subtitle: str = ""
    workers: int = 1  # ground-station processes the fleet's vehicles are shared out over (workers.py)
    worker_of: int = 0  # > 0: this process is a worker of a fleet of that many vehicles (workers.py)
    mocap_relayed: bool = False  # a worker's sim stream comes from its parent (workers.MocapRelay)


async def run(cfg: Config, opts: DaemonOptions) -> int:
    """Fly until the duration ends or a signal arrives; returns the process exit code."""
    sys.stdout.flush()
    sys.stderr.flush()
    out, err = LineWriter(sys.stdout.fileno()), LineWriter(sys.stderr.fileno())

    def _print_event(t: float, text: str) -> None:
        err.line(f"[{time.strftime('%H:%M:%S')}] {text}")

    request = None
    if opts.worker_of == 0:  # system-wide: the fleet's parent asks for all of its workers
        request, line = request_cpu_latency(cfg.host.cpu_latency_us)
        if line:
            _print_event(0, line)
    line = request_realtime(cfg.host.realtime_priority)  # per process: the parent relays, each worker ticks
    if line:
        _print_event(0, line if opts.worker_of == 0 else f"worker pid {os.getpid()}: {line}")
    try:
        if opts.workers > 1 and len(cfg.vehicles) > 1:
            from groundstation import workers

            if len(workers.shards(cfg, opts.workers)) > 1:  # one link for all: one process owns it
                return await workers.supervise(cfg, opts, out, err)
        return await _fly(cfg, opts, out, _print_event)
    finally:
        if request is not None:
            request.release()
        if out.dropped or err.dropped:
            _print_event(0, f"{out.dropped} status and {err.dropped} event lines dropped: nobody was reading them")
        out.close()
        err.close()


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def closing(loop: asyncio.AbstractEventLoop) -> None:
    """The flight is over: the loop's signal handlers go, and SIGINT / SIGTERM are ignored from now
    on (a caller that goes on after run(), as the demo does, restores its own). Before, one that
    came while the logs, sockets and threads were closing (a second Ctrl-C after a kill; a
    supervisor passing one on to a worker that had just landed) ended the process by the signal,
    and a fleet's supervisor reported a worker "died (killed by SIGINT)"."""
    for sig in (*STOP_SIGNALS, signal.SIGUSR1, signal.SIGUSR2):
        loop.remove_signal_handler(sig)
    for sig in STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)


async def _fly(cfg: Config, opts: DaemonOptions, out: LineWriter, say) -> int:
    stem = opts.log_stem or FlightLog.default_stem()
    server: ControlServer | None = None

    def on_event(t: float, text: str) -> None:
        say(t, text)
        if server is not None:
            server.event(t, text)

    fleet = build(cfg, opts.link, opts.vehicle_url, opts.mocap, stem, on_event,
                  part_of_fleet=opts.worker_of > 0, relayed_mocap=opts.worker_of > 0 and opts.mocap_relayed)
    stop = asyncio.Event()
    ending = ["it ended"]  # why, for the screens' last line

    def end(why: str) -> None:
        ending[0] = why
        stop.set()

    try:
        server = ControlServer(fleet, FleetCommands(fleet, lambda text: server.warn(text)),
                               opts.control_path or default_path(cfg.log.dir, stem),
                               lambda: end("shut down by the operator"), opts.stop_on_quit, opts.hand_address,
                               opts.subtitle)
        await server.start()
    except BaseException:
        await fleet.close()
        raise
    say(0, f"control socket: {server.path} (groundstation tui --attach {server.path})")
    signals = {"count": 0}
    loop = asyncio.get_running_loop()

    def on_signal(signame: str) -> None:
        signals["count"] += 1
        if signals["count"] == 1:
            if opts.worker_of == 0:  # a worker's comes from its supervisor, which has said so
                say(0, f"{signame}: landing (press Ctrl-C again to KILL)")
            end(signame)
        else:
            asyncio.ensure_future(fleet.kill())

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, on_signal, sig.name)
    loop.add_signal_handler(signal.SIGUSR1, lambda: asyncio.ensure_future(fleet.resume()))
    loop.add_signal_handler(signal.SIGUSR2, lambda: asyncio.ensure_future(fleet.kill()))
    status_task = asyncio.create_task(_status_printer(fleet, opts.json_status, out))
    code = 0
    try:
        await fleet.start()
        if opts.takeoff and not stop.is_set():
            await fleet.takeoff()
        deadline = None if opts.duration_s is None else time.monotonic() + opts.duration_s
        while not stop.is_set():
            if deadline is not None and time.monotonic() >= deadline:
                say(0, f"duration {opts.duration_s:.0f} s over: landing")
                ending[0] = f"duration {opts.duration_s:.0f} s over"
                break
            if opts.takeoff and fleet.all_landed:
                ending[0] = "every vehicle landed"
                break  # landed by themselves (failsafe, kill, vehicle)
            await asyncio.sleep(0.05)
        if not await fleet.land():
            ending[0] += "; landing not confirmed"
            code = 1
    except (TimeoutError, FlightError) as exc:
        say(0, f"error: {exc}")
        ending[0] = f"error: {exc}"
        await fleet.land(timeout_s=15.0)
        code = 1
    finally:
        status_task.cancel()
        # the state it ends in (disarmed, landed): the last periodic line may be a second older, before the disarm
        _print_status(fleet, opts.json_status, out)
        closing(loop)
        await server.close(ending[0])
        await fleet.close()
    for path in fleet.log_paths:
        say(0, f"flight log: {path}")
    return code


async def _status_printer(fleet: Fleet, as_json: bool, out: LineWriter) -> None:
    while True:
        await asyncio.sleep(1.0)
        _print_status(fleet, as_json, out)


def _print_status(fleet: Fleet, as_json: bool, out: LineWriter) -> None:
    """Per vehicle: one JSON object (with `tick_latency_ms` since the previous line) or one line."""
    for rt in fleet.runtimes:
        snap = rt.snapshot()
        snap["tick_latency_ms"] = rt.latency.take()
        if as_json:
            out.line(json.dumps(snap))
            continue
        p, f = snap["position"], snap["f_hat_norm_n"]
        who = f"v{snap['sysid']:<3} " if len(fleet) > 1 else ""
        out.line(f"{who}{snap['mode']:<12} {snap['flight_mode']:<12} armed={int(snap['armed'])} "
                 f"pos=({p[0]:+.2f},{p[1]:+.2f},{p[2]:+.2f}) m  |f|={f:.2f} N "
                 f"(threshold {snap['threshold_n']:.2f})  mocap {snap['mocap_rate_hz']:.0f} Hz")
