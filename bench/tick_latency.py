"""Tick latency of one vehicle inside the real daemon at 100, 200 and 360 Hz mocap.

Run: python -m bench.tick_latency [--window S]
"""

from __future__ import annotations

import argparse

from bench.fleet_flight import fly

RATES_HZ = (100.0, 200.0, 360.0)


def run(window_s: float = 10.0, rates_hz=RATES_HZ) -> list[dict]:
    return [fly(1, rate, window_s) for rate in rates_hz]


def table(rows: list[dict]) -> str:
    lines = [" mocap Hz | setpoints Hz | ticks | p50 ms | p99 ms | max ms | daemon CPU % of a core | CPU ms per tick",
             "----------|--------------|-------|--------|--------|--------|------------------------|----------------"]
    for r in rows:
        if r.get("failed"):
            lines.append(f" {r['mocap_rate_hz']:8.0f} | did not reach hover: {r['failed']}")
            continue
        lines.append(f" {r['mocap_rate_hz']:8.0f} | {r['rate_hz_mean']:12.1f} | {r['ticks']:5d} | {r['tick_p50_ms']:6.3f} "
                     f"| {r['tick_p99_ms']:6.3f} | {r['tick_max_ms']:6.2f} | {r['cpu_percent']:22.1f} "
                     f"| {r['cpu_ms_per_vehicle_tick']:15.3f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.tick_latency", description=__doc__)
    parser.add_argument("--window", type=float, default=10.0, metavar="S", help="measured hover per rate")
    args = parser.parse_args(argv)
    print(table(run(args.window)))


if __name__ == "__main__":
    main()
