"""N vehicles at 100 Hz mocap from one ground-station daemon (its default --workers, one process per
core, for a fleet): rate, p99 latency and CPU per N; then 16 and 32 again with the daemon and its
workers under SCHED_FIFO (`[host] realtime_priority = 1`), where this user may ask for it.

Run: python -m bench.scale [--window S] [--vehicles 1,4,16,32,64]
"""

from __future__ import annotations

import argparse
import subprocess
import sys

from bench.fleet_flight import fly

FLEET_SIZES = (1, 4, 16, 32, 64)
RATE_HZ = 100.0
HOLDS_RATE_FRACTION = 0.98  # "holds 100 Hz": every vehicle gets at least 98 setpoints a second
HOLDS_P99_MS = 5.0
REALTIME_SIZES = (16, 32)
REALTIME = ("--set", "host.realtime_priority=1")


def run(window_s: float = 10.0, sizes=FLEET_SIZES) -> list[dict]:
    return [fly(n, RATE_HZ, window_s) for n in sizes]


def run_realtime(window_s: float = 10.0, sizes=REALTIME_SIZES) -> list[dict]:
    """The fleets of `sizes` with [host] realtime_priority = 1 (none where this user may not)."""
    if not may_realtime():
        return []
    return [{**fly(n, RATE_HZ, window_s, *REALTIME), "sched": "fifo"} for n in sizes]


def may_realtime() -> bool:
    """This user may run a process under SCHED_FIFO (asked of the kernel, in a process of its own)."""
    probe = "from groundstation.host import request_realtime; print('SCHED_FIFO' in request_realtime(1))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    return out.stdout.strip() == "True"


def holds(row: dict) -> bool:
    return (not row.get("failed") and row.get("modes", ["position"]) == ["position"]
            and row["rate_hz_min"] >= HOLDS_RATE_FRACTION * RATE_HZ and row["tick_p99_ms"] < HOLDS_P99_MS)


def max_vehicles(rows: list[dict], sched: str = "normal") -> int:
    """The largest N measured under that scheduling (normal, or fifo: [host] realtime_priority) that
    holds 100 Hz per vehicle with p99 < 5 ms (0 if none)."""
    return max((r["vehicles"] for r in rows if holds(r) and r.get("sched", "normal") == sched), default=0)


def max_vehicles_realtime(rows: list[dict]) -> int | None:
    """max_vehicles under SCHED_FIFO; None where no fleet was flown under it (this user may not)."""
    return max_vehicles(rows, "fifo") if any(r.get("sched") == "fifo" for r in rows) else None


def table(rows: list[dict]) -> str:
    lines = ["  N | sched  | workers | rate Hz min / mean | p50 ms | p99 ms | max ms | daemon CPU % | CPU ms/vehicle-tick "
             "| sim CPU % (procs) | holds",
             "----|--------|---------|--------------------|--------|--------|--------|--------------|---------------------"
             "|-------------------|------"]
    for r in rows:
        sched = r.get("sched", "normal")
        if r.get("failed"):
            lines.append(f" {r['vehicles']:2d} | {sched:6s} | did not reach hover: {r['failed']}")
            continue
        lines.append(f" {r['vehicles']:2d} | {sched:6s} | {r.get('workers', 0):7d} | {r['rate_hz_min']:7.1f} / {r['rate_hz_mean']:6.1f}   "
                     f"| {r['tick_p50_ms']:6.3f} | {r['tick_p99_ms']:6.3f} | {r['tick_max_ms']:6.2f} | {r['cpu_percent']:12.1f} "
                     f"| {r.get('cpu_ms_per_vehicle_tick', float('nan')):19.3f} "
                     f"| {r['sim_cpu_percent']:8.1f} ({r['sim_processes']})     | {'yes' if holds(r) else 'no'}")
    realtime = max_vehicles_realtime(rows)
    lines.append(f"largest N holding {RATE_HZ:.0f} Hz with p99 < {HOLDS_P99_MS:g} ms: {max_vehicles(rows)}"
                 + ("" if realtime is None else f"; under SCHED_FIFO: {realtime}"))
    lines.append("sched: normal = Linux's fair scheduler; fifo = the daemon and its workers under SCHED_FIFO "
                 "([host] realtime_priority = 1)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.scale", description=__doc__)
    parser.add_argument("--window", type=float, default=10.0, metavar="S", help="measured hover per N")
    parser.add_argument("--vehicles", default=",".join(map(str, FLEET_SIZES)), metavar="N,N,...")
    args = parser.parse_args(argv)
    sizes = [int(v) for v in args.vehicles.split(",")]
    print(table(run(args.window, sizes) + run_realtime(args.window, [n for n in REALTIME_SIZES if n in sizes])))


if __name__ == "__main__":
    main()
