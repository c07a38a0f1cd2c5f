"""Tick-interval statistics of a flight log: how regularly the control loop ran.

    python -m groundstation.tui.tickstats FLIGHT.csv [--mode position] [...]

Each row of the flight log is one tick (`t_s` is `time.monotonic()` at the tick), so the intervals
between rows are the control period as flown; `pose_age_s` shows how late the newest pose was.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from groundstation import flightlog


def stats(path: str, modes: tuple[str, ...] = ("position",)) -> dict:
    d = flightlog.read(path)
    t, mode, age = np.asarray(d["t_s"]), np.asarray(d["mode"]), np.asarray(d["pose_age_s"])
    keep = np.isin(mode[1:], modes) & np.isin(mode[:-1], modes) if modes else np.ones(len(t) - 1, bool)
    dt = np.diff(t)[keep] * 1e3
    ages = age[1:][keep] * 1e3
    if dt.size == 0:
        raise ValueError(f"{path}: no ticks in mode {', '.join(modes)}")
    return {"ticks": int(dt.size), "p50_ms": float(np.percentile(dt, 50)), "p99_ms": float(np.percentile(dt, 99)),
            "max_ms": float(dt.max()), "pose_age_p99_ms": float(np.percentile(ages, 99))}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m groundstation.tui.tickstats", description=__doc__.split("\n\n")[0])
    p.add_argument("logs", nargs="+")
    p.add_argument("--mode", action="append", help="only ticks in this mode (repeatable; default position)")
    args = p.parse_args(argv)
    modes = tuple(args.mode or ("position",))
    for path in args.logs:
        s = stats(path, modes)
        print(f"{path}: {s['ticks']} ticks in {'/'.join(modes)}: interval p50 {s['p50_ms']:.2f} ms, "
              f"p99 {s['p99_ms']:.2f} ms, max {s['max_ms']:.1f} ms; pose age p99 {s['pose_age_p99_ms']:.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
