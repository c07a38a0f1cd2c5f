"""Tick latency with the operator's screen attached, beside headless, in one flight.

One real `groundstation daemon` flies one simulated vehicle at 100 Hz mocap (the processes of
bench/fleet_flight.py). Once it hovers, windows of `window_s` alternate: headless (no screen), then
the real `groundstation tui --attach` in a pseudo-terminal (100×30, the terminal's output drained
as an emulator would take it; hovering, every panel and the plot change on every refresh, so it
repaints at its full rate), headless again, ... `cycles` times, ending headless: on a machine others
share, slow changes of their load then fall on both kinds of window alike. The tick latency of
each kind comes from the flight log's `tick_latency_ms` (mocap datagram received → setpoint sent,
inside the daemon), as in the other benchmarks; the CPU of the daemon and of the TUI from /proc.

Run: python -m bench.tui_attached [--window S] [--cycles N]
"""

from __future__ import annotations

import argparse
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.fleet_flight import FleetFailed, cpu_seconds, readline, start_daemon, start_sims, stop, wait_hovering
from bench.terminal import Terminal
from groundstation import flightlog
from groundstation.tui.simproc import free_udp_ports

RATE_HZ = 100.0
TUI_SETTLE_S = 3.0  # the TUI's start (imports, attach, first screens) before its window
TERMINAL_SIZE = (100, 30)
TARGET_P99_RATIO = 1.5  # the issue's: p99 with a TUI attached within 1.5× of headless


def run(window_s: float = 10.0, cycles: int = 2) -> dict:
    out = Path(tempfile.mkdtemp(prefix="bench-tui-"))
    mav_port = free_udp_ports(2)
    sims, daemon, term = [], None, None
    sock = out / "gs.sock"
    try:
        sims = start_sims(1, mav_port, mav_port + 1, RATE_HZ, out)
        daemon = start_daemon(1, mav_port, mav_port + 1, out, "--control", str(sock))
        try:
            wait_hovering(daemon, 1, out)
        except FleetFailed as exc:
            return {"failed": str(exc)}
        windows = {"headless": [], "tui": []}
        cpu = {"headless": [], "tui": []}

        def measure(kind: str, extra_pid: int | None = None) -> None:
            t0, c0 = time.monotonic(), cpu_seconds(daemon.pid)
            e0 = cpu_seconds(extra_pid) if extra_pid else 0.0
            while time.monotonic() < t0 + window_s:
                readline(daemon, 0.5)  # keep its stdout drained
            t1 = time.monotonic()
            windows[kind].append((t0, t1))
            cpu[kind].append(((cpu_seconds(daemon.pid) - c0) / (t1 - t0),
                              (cpu_seconds(extra_pid) - e0) / (t1 - t0) if extra_pid else None))

        drawn = 0
        measure("headless")
        for _ in range(cycles):
            term = Terminal([sys.executable, "-m", "groundstation.cli", "tui", "--attach", str(sock)], TERMINAL_SIZE)
            settle = time.monotonic()
            while time.monotonic() < settle + TUI_SETTLE_S:
                readline(daemon, 0.5)
            if term.proc.poll() is not None:
                return {"failed": f"the TUI did not start: {term.tail().strip()[-200:]}"}
            drawn0 = term.drawn_bytes
            measure("tui", term.pid)
            drawn += term.drawn_bytes - drawn0
            term.close()
            term = None
            measure("headless")
        daemon.send_signal(signal.SIGUSR2)  # the measurement is over: stop the motors where they are
        time.sleep(0.5)
        daemon.send_signal(signal.SIGINT)
        daemon.communicate(timeout=30)
        (csv,) = out.glob("flight-*.csv")
        log = flightlog.read(csv)
        return {"window_s": window_s, "cycles": cycles, "terminal": f"{TERMINAL_SIZE[0]}x{TERMINAL_SIZE[1]}",
                "tui_drawn_kb_s": round(drawn / (cycles * window_s) / 1e3, 1),
                "headless": _stats(log, windows["headless"], cpu["headless"]),
                "tui": _stats(log, windows["tui"], cpu["tui"])}
    finally:
        if term is not None:
            term.close()
        stop([daemon] if daemon else [], sims)
        shutil.rmtree(out, ignore_errors=True)


def _stats(log: dict, windows: list[tuple[float, float]], cpu: list[tuple[float, float | None]]) -> dict:
    t = np.array(log["t_s"])
    lat = np.array(log["tick_latency_ms"])
    inside = np.zeros(t.shape, bool)
    for t0, t1 in windows:
        inside |= (t >= t0) & (t <= t1)
    modes = sorted({m for m, i in zip(log["mode"], inside) if i})
    lat = lat[inside & np.isfinite(lat)]
    p50, p99 = np.percentile(lat, (50, 99))
    tui_cpu = [c for _, c in cpu if c is not None]
    return {"ticks": int(lat.size), "p50_ms": round(float(p50), 3), "p99_ms": round(float(p99), 3),
            "max_ms": round(float(lat.max()), 3), "modes": modes,
            "daemon_cpu_percent": round(100 * float(np.mean([c for c, _ in cpu])), 1),
            "tui_cpu_percent": round(100 * float(np.mean(tui_cpu)), 1) if tui_cpu else None}


def p99_ratio(result: dict) -> float | None:
    if result.get("failed"):
        return None
    return result["tui"]["p99_ms"] / result["headless"]["p99_ms"]


def table(result: dict) -> str:
    if result.get("failed"):
        return f"did not reach hover: {result['failed']}"
    lines = [" screen                                  | ticks | p50 ms | p99 ms | max ms | daemon CPU % | TUI CPU %",
             "-----------------------------------------|-------|--------|--------|--------|--------------|----------"]
    for kind, label in (("headless", f"headless ({result['cycles'] + 1} windows)"),
                        ("tui", f"tui --attach, {result['terminal']} ({result['cycles']} windows)")):
        r = result[kind]
        tui = f"{r['tui_cpu_percent']:9.1f}" if r["tui_cpu_percent"] is not None else "        -"
        lines.append(f" {label:<39} | {r['ticks']:5d} | {r['p50_ms']:6.3f} | {r['p99_ms']:6.3f} | {r['max_ms']:6.2f} "
                     f"| {r['daemon_cpu_percent']:12.1f} | {tui}")
    lines.append(f"p99 with the TUI / headless: {p99_ratio(result):.2f} (target ≤ {TARGET_P99_RATIO:g}); "
                 f"the TUI drew {result['tui_drawn_kb_s']:.0f} kB/s into its terminal")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.tui_attached", description=__doc__.split("\n\n")[0])
    parser.add_argument("--window", type=float, default=10.0, metavar="S", help="each measured window")
    parser.add_argument("--cycles", type=int, default=2, metavar="N", help="TUI windows (each between headless ones)")
    args = parser.parse_args(argv)
    print(table(run(args.window, args.cycles)))


if __name__ == "__main__":
    main()
