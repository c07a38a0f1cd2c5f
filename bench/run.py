"""`groundstation bench`: the estimator, tick-latency, scale and attached-TUI benchmarks, one table each.

--quick keeps the run under 3 minutes (shorter hover windows, fleets up to 32); --json FILE writes
every figure; --markdown FILE writes the tables with the machine they ran on (BENCHMARKS.md).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

TARGET_P99_MS = 0.5  # one vehicle at 200 Hz
TARGET_CPU_MS = 0.25  # per vehicle-tick, one vehicle at 200 Hz
FULL = {"ukf_steps": 2000, "window_s": 10.0, "fleet_sizes": (1, 4, 16, 32, 64), "tui_cycles": 2}
QUICK = {"ukf_steps": 2000, "window_s": 4.0, "fleet_sizes": (1, 4, 16, 32), "tui_cycles": 1}


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}, "
            f"Python {platform.python_version()}")


def run(quick: bool, say=print) -> dict:
    from bench import recording, scale, tick_latency, tui_attached, ukf  # they import the whole stack: not for --help

    plan = QUICK if quick else FULL
    started = time.monotonic()
    say(f"[1/4] estimator: stock filterpy UKF vs the project's, {plan['ukf_steps']} steps; recording the loop's inputs ...")
    est = ukf.run(plan["ukf_steps"])
    est.update(recording.run())
    say(ukf.table(est))
    say(f"[2/4] tick latency inside the daemon, 1 vehicle, {plan['window_s']:.0f} s per rate ...")
    latency = tick_latency.run(plan["window_s"])
    say(tick_latency.table(latency))
    sizes = plan["fleet_sizes"]
    say(f"[3/4] scale: N = {', '.join(map(str, sizes))} vehicles at 100 Hz, {plan['window_s']:.0f} s each ...")
    # one vehicle at 100 Hz was just measured: reuse it rather than fly it again
    fleets = [r for r in latency if r["mocap_rate_hz"] == scale.RATE_HZ] + scale.run(
        plan["window_s"], [n for n in sizes if n != 1])
    fleets += scale.run_realtime(plan["window_s"], [n for n in scale.REALTIME_SIZES if n in sizes])
    say(scale.table(fleets))
    say(f"[4/4] tick latency with the TUI attached and repainting, beside headless, one flight, "
        f"{2 * plan['tui_cycles'] + 1} windows of {plan['window_s']:.0f} s ...")
    attached = tui_attached.run(plan["window_s"], plan["tui_cycles"])
    say(tui_attached.table(attached))
    at_200, polling = tick_latency.row(latency, 200.0) or {}, tick_latency.row(latency, 200.0, "poll") or {}
    return {
        "machine": machine(), "quick": quick, "duration_s": round(time.monotonic() - started, 1),
        "ukf": est, "ukf_speedup": est["ukf_speedup"],
        "tick_latency": latency,
        "tick_p50_ms_200hz": at_200.get("tick_p50_ms"), "tick_p99_ms_200hz": at_200.get("tick_p99_ms"),
        "cpu_ms_per_vehicle_tick": at_200.get("cpu_ms_per_vehicle_tick"),
        # the same with the daemon holding [host] cpu_latency_us = 0 (None: this user may not)
        "tick_p99_ms_200hz_polling": polling.get("tick_p99_ms"),
        "cpu_ms_per_vehicle_tick_polling": polling.get("cpu_ms_per_vehicle_tick"),
        "scale": fleets, "max_vehicles_100hz": scale.max_vehicles(fleets),
        # the same with the daemon and its workers under SCHED_FIFO (None: this user may not)
        "max_vehicles_100hz_realtime": scale.max_vehicles_realtime(fleets),
        "tui_attached": attached, "tui_p99_ratio": tui_attached.p99_ratio(attached),
    }


def targets(result: dict) -> list[str]:
    """The issue's goals against this run, one line each."""
    from bench import tui_attached

    est = result["ukf"]
    worst = max(est["max_rel_diff_mean"], est["max_rel_diff_cov"])

    def verdict(ok: bool) -> str:
        return "met" if ok else "NOT met"

    def polling(key: str, target: float) -> str:
        value = result.get(key)
        if value is None:
            return ""
        return f"; with [host] cpu_latency_us = 0: {verdict(value <= target)} ({value:.3f} ms)"

    return [
        f"- estimator step ≥ 10× faster than stock filterpy at ≤ 1e-9 relative difference: "
        f"{verdict(result['ukf_speedup'] >= 10 and worst <= 1e-9)} ({result['ukf_speedup']:.0f}×, {worst:.1e})",
        f"- p99 tick latency ≤ {TARGET_P99_MS:g} ms for one vehicle at 200 Hz mocap: "
        + (f"{verdict(p99 <= TARGET_P99_MS)} ({p99:.3f} ms)" if (p99 := result["tick_p99_ms_200hz"]) is not None
           else "NOT met (the flight did not reach hover)") + polling("tick_p99_ms_200hz_polling", TARGET_P99_MS),
        f"- CPU per vehicle-tick ≤ {TARGET_CPU_MS:g} ms for one vehicle at 200 Hz (the daemon's CPU time over its ticks): "
        + (f"{verdict(cpu <= TARGET_CPU_MS)} ({cpu:.3f} ms)" if (cpu := result.get("cpu_ms_per_vehicle_tick")) is not None
           else "NOT met (the flight did not reach hover)") + polling("cpu_ms_per_vehicle_tick_polling", TARGET_CPU_MS),
        f"- ≥ 32 vehicles at 100 Hz each from one daemon on this machine, simulators included: "
        f"{verdict(result['max_vehicles_100hz'] >= 32)} "
        f"(largest N measured holding 100 Hz with p99 < 5 ms: {result['max_vehicles_100hz']})"
        + ("" if (rt := result.get("max_vehicles_100hz_realtime")) is None
           else f"; with [host] realtime_priority = 1: {verdict(rt >= 32)} ({rt})"),
        f"- p99 tick latency with the TUI attached and repainting within {tui_attached.TARGET_P99_RATIO:g}× of "
        f"headless, side by side in one flight: "
        + (f"{verdict(ratio <= tui_attached.TARGET_P99_RATIO)} ({result['tui_attached']['tui']['p99_ms']:.3f} vs "
           f"{result['tui_attached']['headless']['p99_ms']:.3f} ms, {ratio:.2f}×)"
           if (ratio := result["tui_p99_ratio"]) is not None else "NOT met (the flight did not reach hover)"),
    ]


def markdown(result: dict, command: str) -> str:
    from bench import scale, tick_latency, tui_attached, ukf

    return "\n".join([
        "# Benchmarks", "",
        f"Machine: {result['machine']}.  ",
        f"Command: `{command}` ({result['duration_s']:.0f} s{', quick' if result['quick'] else ''}).  ",
        f"Date: {time.strftime('%Y-%m-%d')}.", "",
        "## Targets", "", *targets(result), "",
        "## Estimator step (predict + update)", "", "```", ukf.table(result["ukf"]), "```", "",
        "## Tick latency: mocap datagram on the socket → SET_ATTITUDE_TARGET sent, inside the daemon", "",
        "```", tick_latency.table(result["tick_latency"]), "```", "",
        "## Scale: N vehicles at 100 Hz mocap from one daemon (its workers: one process per core)", "",
        "```", scale.table(result["scale"]), "```", "",
        "## Tick latency with the operator's screen attached (`groundstation tui --attach`), beside headless", "",
        "```", tui_attached.table(result["tui_attached"]), "```", "",
    ])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="groundstation bench", description=__doc__)
    add_arguments(parser)
    return run_cli(parser.parse_args(argv))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="a run under 3 minutes")
    parser.add_argument("--json", metavar="FILE", help="write every figure as JSON")
    parser.add_argument("--markdown", metavar="FILE", help="write the tables and the machine (BENCHMARKS.md)")


def run_cli(args: argparse.Namespace) -> int:
    result = run(args.quick, say=lambda text: print(text, flush=True))
    print("\n".join(targets(result)) + f"\n({result['duration_s']:.0f} s)")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    if args.markdown:
        command = "groundstation bench" + (" --quick" if args.quick else "")
        Path(args.markdown).write_text(markdown(result, command))
    return 0


if __name__ == "__main__":
    sys.exit(main())
