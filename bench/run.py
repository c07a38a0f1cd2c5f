"""`groundstation bench`: the estimator, tick-latency and scale benchmarks, one table each.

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

FULL = {"ukf_steps": 2000, "window_s": 10.0, "fleet_sizes": (1, 4, 16, 32, 64)}
QUICK = {"ukf_steps": 2000, "window_s": 4.0, "fleet_sizes": (1, 4, 16, 32)}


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
    from bench import recording, scale, tick_latency, ukf  # the benchmarks import the whole stack: not for --help

    plan = QUICK if quick else FULL
    started = time.monotonic()
    say(f"[1/3] estimator: stock filterpy UKF vs the project's, {plan['ukf_steps']} steps; recording the loop's inputs ...")
    est = ukf.run(plan["ukf_steps"])
    est.update(recording.run())
    say(ukf.table(est))
    say(f"[2/3] tick latency inside the daemon, 1 vehicle, {plan['window_s']:.0f} s per rate ...")
    latency = tick_latency.run(plan["window_s"])
    say(tick_latency.table(latency))
    sizes = plan["fleet_sizes"]
    say(f"[3/3] scale: N = {', '.join(map(str, sizes))} vehicles at 100 Hz, {plan['window_s']:.0f} s each ...")
    # one vehicle at 100 Hz was just measured: reuse it rather than fly it again
    fleets = [r for r in latency if r["mocap_rate_hz"] == scale.RATE_HZ] + scale.run(
        plan["window_s"], [n for n in sizes if n != 1])
    say(scale.table(fleets))
    by_rate = {r["mocap_rate_hz"]: r for r in latency}
    return {
        "machine": machine(), "quick": quick, "duration_s": round(time.monotonic() - started, 1),
        "ukf": est, "ukf_speedup": est["ukf_speedup"],
        "tick_latency": latency,
        "tick_p50_ms_200hz": by_rate[200.0].get("tick_p50_ms"), "tick_p99_ms_200hz": by_rate[200.0].get("tick_p99_ms"),
        "scale": fleets, "max_vehicles_100hz": scale.max_vehicles(fleets),
    }


def targets(result: dict) -> list[str]:
    """The issue's goals against this run, one line each."""
    est = result["ukf"]
    worst = max(est["max_rel_diff_mean"], est["max_rel_diff_cov"])

    def verdict(ok: bool) -> str:
        return "met" if ok else "NOT met"

    return [
        f"- estimator step ≥ 10× faster than stock filterpy at ≤ 1e-9 relative difference: "
        f"{verdict(result['ukf_speedup'] >= 10 and worst <= 1e-9)} ({result['ukf_speedup']:.0f}×, {worst:.1e})",
        f"- p99 tick latency ≤ 1 ms for one vehicle at 200 Hz mocap: "
        + (f"{verdict(p99 <= 1.0)} ({p99:.3f} ms)" if (p99 := result["tick_p99_ms_200hz"]) is not None
           else "NOT met (the flight did not reach hover)"),
        f"- ≥ 32 vehicles at 100 Hz each from one ground-station process: {verdict(result['max_vehicles_100hz'] >= 32)} "
        f"(largest N measured holding 100 Hz with p99 < 5 ms: {result['max_vehicles_100hz']})",
    ]


def markdown(result: dict, command: str) -> str:
    from bench import scale, tick_latency, ukf

    return "\n".join([
        "# Benchmarks", "",
        f"Machine: {result['machine']}.  ",
        f"Command: `{command}` ({result['duration_s']:.0f} s{', quick' if result['quick'] else ''}).  ",
        f"Date: {time.strftime('%Y-%m-%d')}.", "",
        "## Targets", "", *targets(result), "",
        "## Estimator step (predict + update)", "", "```", ukf.table(result["ukf"]), "```", "",
        "## Tick latency: mocap datagram on the socket → SET_ATTITUDE_TARGET sent, inside the daemon", "",
        "```", tick_latency.table(result["tick_latency"]), "```", "",
        "## Scale: N vehicles at 100 Hz mocap from one ground-station process", "",
        "```", scale.table(result["scale"]), "```", "",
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
