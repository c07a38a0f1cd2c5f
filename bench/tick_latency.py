"""Tick latency of one vehicle inside the real daemon at 100, 200 and 360 Hz mocap, and beside
each rate the machine's floor: the CPU a bare asyncio process spends per datagram it is woken for
and answers at that rate (bench.wakeup_floor), measured in the same run.

Run: python -m bench.tick_latency [--window S]
"""

from __future__ import annotations

import argparse

from bench.fleet_flight import fly
from bench.wakeup_floor import measure as wakeup_floor

RATES_HZ = (100.0, 200.0, 360.0)


def run(window_s: float = 10.0, rates_hz=RATES_HZ) -> list[dict]:
    rows = []
    for rate in rates_hz:
        row = fly(1, rate, window_s)
        row["floor_ms_per_tick"] = wakeup_floor(rate, min(window_s, 5.0))["cpu_ms_per_datagram"]
        rows.append(row)
    return rows


def table(rows: list[dict]) -> str:
    lines = [" mocap Hz | setpoints Hz | ticks | p50 ms | p99 ms | max ms | daemon CPU % of a core | CPU ms per tick"
             " | machine floor ms",
             "----------|--------------|-------|--------|--------|--------|------------------------|----------------"
             "|-----------------"]
    for r in rows:
        if r.get("failed"):
            lines.append(f" {r['mocap_rate_hz']:8.0f} | did not reach hover: {r['failed']}")
            continue
        lines.append(f" {r['mocap_rate_hz']:8.0f} | {r['rate_hz_mean']:12.1f} | {r['ticks']:5d} | {r['tick_p50_ms']:6.3f} "
                     f"| {r['tick_p99_ms']:6.3f} | {r['tick_max_ms']:6.2f} | {r['cpu_percent']:22.1f} "
                     f"| {r['cpu_ms_per_vehicle_tick']:15.3f} | "
                     + (f"{r['floor_ms_per_tick']:16.3f}" if "floor_ms_per_tick" in r else f"{'-':>16s}"))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.tick_latency", description=__doc__)
    parser.add_argument("--window", type=float, default=10.0, metavar="S", help="measured hover per rate")
    args = parser.parse_args(argv)
    print(table(run(args.window)))


if __name__ == "__main__":
    main()
