"""Where a tick's CPU goes: cProfile of the real daemon over a hover window, grouped by part.

The daemon is the one bench/fleet_flight.py flies (real processes, UDP, the simulated fleet), in one
process (`--workers 1`), started under this
module's `--daemon` wrapper, which profiles its main thread (the event loop) only between
two signals the harness sends once every vehicle hovers (take-off and calibration stay out of it),
timed by the thread's CPU clock (the event loop's idle wait costs nothing, a sendto what the kernel
spends in it).
The table groups each function's own time (tottime) by the part of the stack it belongs to, per
vehicle-tick; the list after it names the costliest functions. cProfile's own overhead makes every
call look dearer than it is (roughly ×1.5 here): the shares are the result, not the absolute times.

Run: python -m bench.profile_tick [--vehicles N] [--rate HZ] [--window S] [--top K]
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path

from bench.fleet_flight import FleetFailed, readline, start_sims, stop, wait_hovering, _figures
from groundstation.tui.simproc import free_udp_ports

START, STOP = signal.SIGRTMIN, signal.SIGRTMIN + 1
# the part of the stack a function belongs to, by the first matching fragment of its file path
PARTS = (("estimator", "groundstation/estimation/"), ("control loop", "groundstation/loop.py"),
         ("control loop", "groundstation/control/"), ("control loop", "groundstation/safety.py"),
         ("control loop", "groundstation/mission.py"), ("control loop", "groundstation/identification/"),
         ("control loop", "groundstation/frames.py"), ("runtime, fleet", "groundstation/runtime.py"),
         ("runtime, fleet", "groundstation/fleet"), ("MAVLink link", "groundstation/link/"),
         ("MAVLink link", "pymavlink"), ("mocap", "groundstation/mocap/"), ("flight log", "flightlog.py"),
         ("status, control socket", "control_socket.py"), ("status, control socket", "daemon.py"),
         ("status, control socket", "groundstation/lines.py"), ("status, control socket", "groundstation/tui/"),
         ("status, control socket", "json"), ("asyncio", "asyncio"), ("numpy", "numpy"))


def part_of(filename: str) -> str:
    for part, fragment in PARTS:
        if fragment in filename:
            return part
    return "other (builtins, C calls)"


def profile(n: int, rate_hz: float, window_s: float, top: int = 25) -> dict:
    """Fly n vehicles at rate_hz with the daemon profiled over window_s of hover."""
    out = Path(tempfile.mkdtemp(prefix=f"bench-profile-{n}v-"))
    mav_port = free_udp_ports(n + 1)
    sims, daemon = [], None
    stats_path = out / "daemon.prof"
    try:
        sims = start_sims(n, mav_port, mav_port + n, rate_hz, out)
        daemon = _start_profiled_daemon(n, mav_port, mav_port + n, out, stats_path)
        window = measured_window(daemon, n, rate_hz, window_s, out, stats_path, len(sims))
        if "failed" in window:
            return window
        return _summary(pstats.Stats(str(stats_path)), window["ticks"], n, rate_hz, window["window_s"], top)
    finally:
        stop([daemon] if daemon else [], sims)
        shutil.rmtree(out, ignore_errors=True)


def measured_window(daemon, n: int, rate_hz: float, window_s: float, out: Path, result_path: Path,
                    sim_processes: int) -> dict:
    """Once every vehicle hovers, START, window_s of flight, STOP; then until the daemon has written
    result_path, and the motors stopped: {ticks, window_s}, or {failed} (FleetFailed's reason)."""
    try:
        wait_hovering(daemon, n, out)
    except FleetFailed as exc:
        return {"failed": str(exc)}
    daemon.send_signal(START)
    t0 = time.monotonic()
    while time.monotonic() < t0 + window_s:
        readline(daemon, 0.5)
    t1 = time.monotonic()
    daemon.send_signal(STOP)
    deadline = time.monotonic() + 30.0
    while not result_path.exists() and time.monotonic() < deadline:
        readline(daemon, 0.2)
    daemon.send_signal(signal.SIGUSR2)
    time.sleep(0.5)
    daemon.send_signal(signal.SIGINT)
    daemon.communicate(timeout=30)
    return {"ticks": _figures(out, n, rate_hz, t0, t1, 0.0, 0.0, sim_processes)["ticks"], "window_s": t1 - t0}


def _start_profiled_daemon(n: int, mav_port: int, mocap_port: int, out: Path, stats_path: Path):
    import subprocess

    return subprocess.Popen(
        [sys.executable, "-m", "bench.profile_tick", "--daemon", str(stats_path), "daemon", "--vehicles", str(n),
         "--workers", "1", "--json", "--mocap", f"sim:127.0.0.1:{mocap_port}", "--set", f"link.url=udpin:127.0.0.1:{mav_port}",
         "--set", f"log.dir={out}"],
        stdout=subprocess.PIPE, stderr=open(out / "daemon.err", "w"), text=True)


def _summary(stats: pstats.Stats, ticks: int, n: int, rate_hz: float, window_s: float, top: int) -> dict:
    parts: dict[str, float] = {}
    rows = []
    total = 0.0
    for (filename, line, name), (_, calls, tottime, cumtime, _) in stats.stats.items():
        part = part_of(filename)
        parts[part] = parts.get(part, 0.0) + tottime
        total += tottime
        rows.append((tottime, calls, cumtime, f"{Path(filename).name}:{line}({name})", part))
    rows.sort(reverse=True)
    per_tick = 1e3 / max(ticks, 1)
    return {"vehicles": n, "rate_hz": rate_hz, "window_s": round(window_s, 2), "ticks": ticks,
            "profiled_ms_per_tick": round(total * per_tick, 4),
            "parts_ms_per_tick": {k: round(v * per_tick, 4) for k, v in sorted(parts.items(), key=lambda kv: -kv[1])},
            "top": [{"function": f, "part": p, "calls_per_tick": round(c / max(ticks, 1), 2),
                     "own_us_per_tick": round(t * per_tick * 1e3, 2), "cum_us_per_tick": round(cum * per_tick * 1e3, 2)}
                    for t, c, cum, f, p in rows[:top]]}


def table(r: dict) -> str:
    if r.get("failed"):
        return f"did not reach hover: {r['failed']}"
    lines = [f"{r['vehicles']} vehicle(s) at {r['rate_hz']:g} Hz, {r['ticks']} ticks in {r['window_s']:g} s, "
             f"{r['profiled_ms_per_tick']:.3f} ms profiled per vehicle-tick",
             "", " part                      | ms per vehicle-tick | share",
             "---------------------------|---------------------|------"]
    total = r["profiled_ms_per_tick"] or 1.0
    for part, ms in r["parts_ms_per_tick"].items():
        lines.append(f" {part:<25} | {ms:19.4f} | {100 * ms / total:4.0f} %")
    lines += ["", " own µs/tick | cum µs/tick | calls/tick | function", "-------------|-------------|------------|---------"]
    for row in r["top"]:
        lines.append(f" {row['own_us_per_tick']:11.2f} | {row['cum_us_per_tick']:11.2f} | {row['calls_per_tick']:10.2f} "
                     f"| {row['function']}")
    return "\n".join(lines)


def _daemon(stats_path: str, argv: list[str]) -> int:
    """Run `groundstation <argv>`, profiling the main thread between the START and STOP signals."""
    from groundstation import cli

    # the main thread's CPU time, not the wall clock: the event loop's idle wait in epoll is no cost
    profiler = cProfile.Profile(time.thread_time)
    signal.signal(START, lambda *_: profiler.enable())

    def dump(*_) -> None:
        profiler.disable()
        profiler.dump_stats(stats_path + ".part")
        os.replace(stats_path + ".part", stats_path)  # whole, once the harness sees it

    signal.signal(STOP, dump)
    return cli.main(argv)


def flight_parser(prog: str, description: str, window_s: float) -> argparse.ArgumentParser:
    """--vehicles, --rate and --window: the measured flight of this module and bench.tick_parts."""
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--vehicles", type=int, default=1, metavar="N")
    parser.add_argument("--rate", type=float, default=200.0, metavar="HZ")
    parser.add_argument("--window", type=float, default=window_s, metavar="S")
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--daemon"]:
        return _daemon(argv[1], argv[2:])
    parser = flight_parser("python -m bench.profile_tick", __doc__, 10.0)
    parser.add_argument("--top", type=int, default=25, metavar="K")
    args = parser.parse_args(argv)
    print(table(profile(args.vehicles, args.rate, args.window, args.top)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
