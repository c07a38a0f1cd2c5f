"""Tick latency of one vehicle inside the real daemon at 100, 200 and 360 Hz mocap, and beside
each rate the machine's floor: the CPU a bare asyncio process spends per datagram it is woken for
and answers at that rate (bench.wakeup_floor), measured in the same run. At 200 Hz a second flight
right after the first, with `[host] cpu_latency_us = 0` (idle CPUs poll instead of halting:
groundstation/host.py), where this user may ask for it.

Run: python -m bench.tick_latency [--window S]
"""

from __future__ import annotations

import argparse

from bench.fleet_flight import fly
from bench.wakeup_floor import measure as wakeup_floor
from groundstation.host import request_cpu_latency

RATES_HZ = (100.0, 200.0, 360.0)


POLLING_RATE_HZ = 200.0
POLLING = ("--set", "host.cpu_latency_us=0")


def run(window_s: float = 10.0, rates_hz=RATES_HZ) -> list[dict]:
    rows = []
    for rate in rates_hz:
        row = fly(1, rate, window_s)
        row["floor_ms_per_tick"] = wakeup_floor(rate, min(window_s, 5.0))["cpu_ms_per_datagram"]
        row["idle"] = "halt"
        rows.append(row)
        if rate == POLLING_RATE_HZ and may_poll():
            rows.append({**fly(1, rate, window_s, *POLLING), "idle": "poll"})
    return rows


def may_poll() -> bool:
    """This user may hold a CPU-latency request (the daemon would, with cpu_latency_us = 0)."""
    request, _ = request_cpu_latency(0)
    if request is None:
        return False
    request.release()
    return True


def row(rows: list[dict], rate_hz: float, idle: str = "halt") -> dict | None:
    """The flight at `rate_hz` with the CPUs' idle states as given (halt: as they are; poll: held at 0 µs)."""
    return next((r for r in rows if r["mocap_rate_hz"] == rate_hz and r.get("idle", "halt") == idle), None)


def table(rows: list[dict]) -> str:
    lines = [" mocap Hz | idle CPUs | setpoints Hz | ticks | p50 ms | p99 ms | max ms | daemon CPU % of a core "
             "| CPU ms per tick | machine floor ms",
             "----------|-----------|--------------|-------|--------|--------|--------|------------------------"
             "|-----------------|-----------------"]
    for r in rows:
        idle = r.get("idle", "halt")
        if r.get("failed"):
            lines.append(f" {r['mocap_rate_hz']:8.0f} | {idle:>9s} | did not reach hover: {r['failed']}")
            continue
        lines.append(f" {r['mocap_rate_hz']:8.0f} | {idle:>9s} | {r['rate_hz_mean']:12.1f} | {r['ticks']:5d} | {r['tick_p50_ms']:6.3f} "
                     f"| {r['tick_p99_ms']:6.3f} | {r['tick_max_ms']:6.2f} | {r['cpu_percent']:22.1f} "
                     f"| {r['cpu_ms_per_vehicle_tick']:15.3f} | "
                     + (f"{r['floor_ms_per_tick']:16.3f}" if "floor_ms_per_tick" in r else f"{'-':>16s}"))
    if any(r.get("idle") == "poll" for r in rows):
        lines.append("idle CPUs: halt = as the machine has them; poll = the daemon holding [host] cpu_latency_us = 0")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.tick_latency", description=__doc__)
    parser.add_argument("--window", type=float, default=10.0, metavar="S", help="measured hover per rate")
    args = parser.parse_args(argv)
    print(table(run(args.window)))


if __name__ == "__main__":
    main()
