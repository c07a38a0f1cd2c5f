"""One measured flight: N simulated vehicles flown by one real `groundstation daemon` over UDP.

The simulators run as their own processes (`sim-vehicle --count`, up to 16 vehicles each); the
ground station is the real daemon, as a user starts it, with `--vehicles N` (and its default
`--workers`, one per core: a fleet is shared out over that many worker processes). Once every
vehicle hovers, a window of `window_s` is measured:
- tick latency per tick, from the flight logs' `tick_latency_ms` (the mocap datagram's kernel
  receive time to its SET_ATTITUDE_TARGET leaving the socket, timed inside the daemon);
- control rate per vehicle: setpoints per second (flight-log rows in the window);
- CPU share of the daemon, its workers included (and of the simulators), from /proc/PID/stat over
  the window, and that CPU time per vehicle-tick (all of it: ticks, telemetry, status, the relay).
A fleet the ground station cannot fly (every vehicle must reach hover first) is a row with
`failed` saying why (its own failsafe's words, e.g. mocap poses too old to fuse), not an error.
"""

from __future__ import annotations

import json
import os
import selectors
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from groundstation import flightlog
from groundstation.tui.simproc import free_udp_ports

VEHICLES_PER_SIM = 16


class FleetFailed(RuntimeError):
    """The ground station did not get every vehicle to hover."""
READY_TIMEOUT_S = 30.0
HOVER_TIMEOUT_S = 60.0
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far, s."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


def tree_pids(pid: int) -> list[int]:
    """A process and its descendants (the daemon and its workers)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                todo += [int(c) for c in (task / "children").read_text().split()]
            except OSError:
                pass
    return out


def tree_cpu_seconds(pids: list[int]) -> float:
    total = 0.0
    for p in pids:
        try:
            total += cpu_seconds(p)
        except OSError:  # gone
            pass
    return total


def start_sims(n: int, mav_port: int, mocap_port: int, rate_hz: float, out: Path) -> list[subprocess.Popen]:
    base = [sys.executable, "-m", "sim_bridge.cli", "--mavlink", f"udpout:127.0.0.1:{mav_port}",
            "--mocap", f"127.0.0.1:{mocap_port}", "--mocap-rate", str(rate_hz)]
    sims = []
    for first in range(1, n + 1, VEHICLES_PER_SIM):
        cmd = list(base)
        if n > 1:
            cmd += ["--count", str(min(VEHICLES_PER_SIM, n - first + 1)), "--first", str(first), "--fleet-size", str(n)]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=open(out / f"sim{first}.err", "w"), text=True)
        sims.append(proc)
        line = readline(proc, READY_TIMEOUT_S)
        if not line.startswith("sim-vehicle ready"):
            raise RuntimeError(f"sim-vehicle did not start: {line!r}")
    return sims


def start_daemon(n: int, mav_port: int, mocap_port: int, out: Path, *extra: str) -> subprocess.Popen:
    """The real `groundstation daemon --vehicles n --json`, as a user starts it; stderr to out/daemon.err."""
    return subprocess.Popen(
        [sys.executable, "-m", "groundstation.cli", "daemon", "--vehicles", str(n), "--json",
         "--mocap", f"sim:127.0.0.1:{mocap_port}", "--set", f"link.url=udpin:127.0.0.1:{mav_port}",
         "--set", f"log.dir={out}", *extra],
        stdout=subprocess.PIPE, stderr=open(out / "daemon.err", "w"), text=True)


def readline(proc: subprocess.Popen, timeout_s: float) -> str:
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    if not sel.select(timeout_s):
        return ""
    return proc.stdout.readline().strip()


def fly(n: int, mocap_rate_hz: float, window_s: float, *daemon_args: str) -> dict:
    """Fly n vehicles at the mocap rate (the daemon given `daemon_args` too, e.g. --set ...); the
    window's figures (see the module docstring)."""
    out = Path(tempfile.mkdtemp(prefix=f"bench-{n}v-{int(mocap_rate_hz)}hz-"))
    mav_port = free_udp_ports(n + 1)  # one block, so the mocap port cannot fall among the vehicles'
    mocap_port = mav_port + n
    sims, daemon = [], None
    try:
        sims = start_sims(n, mav_port, mocap_port, mocap_rate_hz, out)
        daemon = start_daemon(n, mav_port, mocap_port, out, *daemon_args)
        try:
            wait_hovering(daemon, n, out)
        except FleetFailed as exc:
            return {"vehicles": n, "mocap_rate_hz": mocap_rate_hz, "failed": str(exc)}
        pids = tree_pids(daemon.pid)
        t0, cpu0 = time.monotonic(), tree_cpu_seconds(pids)
        sim_cpu0 = [cpu_seconds(p.pid) for p in sims]
        while time.monotonic() < t0 + window_s:
            readline(daemon, 0.5)  # keep its stdout drained
        t1, cpu1 = time.monotonic(), tree_cpu_seconds(pids)
        sim_cpu = sum(cpu_seconds(p.pid) - c for p, c in zip(sims, sim_cpu0)) / (t1 - t0)
        daemon.send_signal(signal.SIGUSR2)  # the measurement is over: stop the motors where they are
        time.sleep(0.5)
        daemon.send_signal(signal.SIGINT)
        daemon.communicate(timeout=30)
        row = _figures(out, n, mocap_rate_hz, t0, t1, (cpu1 - cpu0) / (t1 - t0), sim_cpu, len(sims))
        row["workers"] = len(pids) - 1
        row["cpu_ms_per_vehicle_tick"] = round(1e3 * (cpu1 - cpu0) / max(row["ticks"], 1), 4)
        return row
    finally:
        stop([daemon] if daemon else [], sims)
        shutil.rmtree(out, ignore_errors=True)


def stop(daemons: list[subprocess.Popen], sims: list[subprocess.Popen]) -> None:
    for proc in daemons + sims:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    for proc in daemons + sims:
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()


def wait_hovering(daemon: subprocess.Popen, n: int, out: Path) -> None:
    """Until every vehicle reports mode `position` (took off, calibrated, holding)."""
    modes: dict[int, str] = {}
    deadline = time.monotonic() + HOVER_TIMEOUT_S
    while time.monotonic() < deadline:
        if daemon.poll() is not None:
            raise FleetFailed(_why(out, f"the daemon exited ({daemon.returncode})"))
        line = readline(daemon, 1.0)
        if not line.startswith("{"):
            continue
        snap = json.loads(line)
        modes[snap["sysid"]] = snap["mode"]
        if len(modes) == n and all(m == "position" for m in modes.values()):
            return
    raise FleetFailed(_why(out, f"not all {n} vehicles hovering after {HOVER_TIMEOUT_S:.0f} s"))


def _why(out: Path, default: str) -> str:
    """The daemon's first failsafe line (else its first error), without its time stamp."""
    lines = (out / "daemon.err").read_text().splitlines()
    for key in ("failsafe", "error:", "died"):
        for line in lines:
            if key in line:
                return line.split("] ", 1)[-1]
    return default


def _figures(out: Path, n: int, rate_hz: float, t0: float, t1: float, cpu: float, sim_cpu: float,
             sim_processes: int) -> dict:
    latencies, rates, modes = [], [], set()
    for csv in sorted(out.glob("*.csv")):
        log = flightlog.read(csv)
        t = np.array(log["t_s"])
        inside = (t >= t0) & (t <= t1)
        lat = np.array(log["tick_latency_ms"])[inside]
        latencies.append(lat[np.isfinite(lat)])
        rates.append(inside.sum() / (t1 - t0))
        modes |= {m for m, i in zip(log["mode"], inside) if i}
    if len(rates) != n:
        raise RuntimeError(f"{len(rates)} flight logs for {n} vehicles in {out}")
    lat = np.concatenate(latencies)
    p50, p99 = np.percentile(lat, (50, 99))
    return {"vehicles": n, "mocap_rate_hz": rate_hz, "window_s": round(t1 - t0, 2),
            "rate_hz_min": round(float(min(rates)), 1), "rate_hz_mean": round(float(np.mean(rates)), 1),
            "tick_p50_ms": round(float(p50), 3), "tick_p99_ms": round(float(p99), 3),
            "tick_max_ms": round(float(lat.max()), 3), "ticks": int(lat.size),
            "cpu_percent": round(100 * cpu, 1), "sim_cpu_percent": round(100 * sim_cpu, 1),
            "sim_processes": sim_processes, "modes": sorted(modes)}
