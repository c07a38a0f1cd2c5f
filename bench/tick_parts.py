"""Where a tick's CPU goes, without a profiler's distortion: the thread's CPU time around each of
the daemon's main parts (time.thread_time_ns before and after the call, ~0.3 µs a timing), where
cProfile times every call and makes the small ones look dear.

The daemon is bench.fleet_flight's (real processes, UDP, the simulated fleet) in one process
(`--workers 1`), started under this module's `--daemon` wrapper, which wraps the functions of
PARTS and counts only between two signals the harness sends once every vehicle hovers. Each row
is inclusive (a part's time includes the parts called inside it), per vehicle-tick.

Run: python -m bench.tick_parts [--vehicles N] [--rate HZ] [--window S]
"""

from __future__ import annotations

import importlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.fleet_flight import start_sims, stop
from bench.profile_tick import START, STOP, flight_parser, measured_window
from groundstation.tui.simproc import free_udp_ports

# (module, class, method, label), a label's indentation its nesting in a tick
PARTS = (
    ("groundstation.mocap.sim", "SimMocap", "_on_readable", "mocap datagram: parse, tick, ODOMETRY"),
    ("groundstation.replay.recorder", "RecordingLoop", "step", "  the input log around the loop's step"),
    ("groundstation.loop", "ControlLoop", "step", "    ControlLoop.step"),
    ("groundstation.loop", "ControlLoop", "_fuse", "      fuse the pose (and the IMU samples due)"),
    ("groundstation.estimation.base", "ErrorStateUKF", "predict", "        estimator predict"),
    ("groundstation.estimation.base", "ErrorStateUKF", "update", "        estimator pose update"),
    ("groundstation.estimation.base", "ErrorStateUKF", "update_imu", "        estimator IMU update"),
    ("groundstation.estimation.base", "ErrorStateUKF", "state", "      estimator state()"),
    ("groundstation.estimation.base", "ErrorStateUKF", "predicted", "      estimator predicted()"),
    ("groundstation.link.mavlink", "MavlinkLink", "send", "  SET_ATTITUDE_TARGET + ODOMETRY, one datagram"),
    ("groundstation.flightlog", "FlightLog", "record_values", "  flight log row"),
    ("groundstation.runtime", "Runtime", "_supervise", "  supervise"),
    ("groundstation.link.mavlink", "MavlinkPort", "_on_readable", "vehicle datagrams (HIGHRES_IMU and the rest)"),
    ("groundstation.link.mavlink", "MavlinkPort", "_fast_imu", "  HIGHRES_IMU without pymavlink's parser"),
    ("groundstation.link.mavlink", "MavlinkLink", "_on_imu", "    the sample to the loop"),
    ("groundstation.link.mavlink", "MavlinkPort", "_handle", "  pymavlink-parsed frames"),
)


def measure(n: int, rate_hz: float, window_s: float) -> dict:
    """Fly n vehicles at rate_hz; the parts' CPU over window_s of hover, µs per vehicle-tick."""
    out = Path(tempfile.mkdtemp(prefix=f"bench-parts-{n}v-"))
    mav_port = free_udp_ports(n + 1)
    result_path = out / "parts.json"
    sims, daemon = [], None
    try:
        sims = start_sims(n, mav_port, mav_port + n, rate_hz, out)
        daemon = subprocess.Popen(
            [sys.executable, "-m", "bench.tick_parts", "--daemon", str(result_path), "daemon", "--vehicles", str(n),
             "--workers", "1", "--json", "--mocap", f"sim:127.0.0.1:{mav_port + n}",
             "--set", f"link.url=udpin:127.0.0.1:{mav_port}", "--set", f"log.dir={out}"],
            stdout=subprocess.PIPE, stderr=open(out / "daemon.err", "w"), text=True)
        window = measured_window(daemon, n, rate_hz, window_s, out, result_path, len(sims))
        if "failed" in window:
            return window
        ticks = window["ticks"]
        parts = json.loads(result_path.read_text())
        per_tick = 1e-3 / max(ticks, 1)
        return {"vehicles": n, "rate_hz": rate_hz, "window_s": round(window["window_s"], 2), "ticks": ticks,
                "cpu_us_per_tick": round(parts.pop("__process__")[0] * per_tick, 1),
                "parts": {label: {"us_per_tick": round(ns * per_tick, 1),
                                  "calls_per_tick": round(calls / max(ticks, 1), 2)}
                          for label, (ns, calls) in parts.items()}}
    finally:
        stop([daemon] if daemon else [], sims)
        shutil.rmtree(out, ignore_errors=True)


def table(r: dict) -> str:
    if r.get("failed"):
        return f"did not reach hover: {r['failed']}"
    lines = [f"{r['vehicles']} vehicle(s) at {r['rate_hz']:g} Hz, {r['ticks']} ticks in {r['window_s']:g} s: "
             f"{r['cpu_us_per_tick']:.0f} µs of the process's CPU per vehicle-tick", "",
             " part (inclusive)                                      | µs per vehicle-tick | calls per tick",
             "-------------------------------------------------------|---------------------|---------------"]
    for label, p in r["parts"].items():
        lines.append(f" {label:<53} | {p['us_per_tick']:19.1f} | {p['calls_per_tick']:14.2f}")
    return "\n".join(lines)


def _daemon(result_path: str, argv: list[str]) -> int:
    """Run `groundstation <argv>` with PARTS timed between the START and STOP signals."""
    totals = {label: [0, 0] for *_, label in PARTS}
    counting = [False]
    clock = time.thread_time_ns

    def timed(fn, total):
        def wrapper(*args, **kwargs):
            if not counting[0]:
                return fn(*args, **kwargs)
            t = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                total[0] += clock() - t
                total[1] += 1
        return wrapper

    for module, cls_name, method, label in PARTS:
        cls = getattr(importlib.import_module(module), cls_name)
        setattr(cls, method, timed(getattr(cls, method), totals[label]))
    process_t0 = [0]

    def start(*_) -> None:
        process_t0[0] = time.process_time_ns()
        counting[0] = True

    def dump(*_) -> None:
        counting[0] = False
        out = {"__process__": [time.process_time_ns() - process_t0[0], 1], **totals}
        Path(result_path + ".part").write_text(json.dumps(out))
        os.replace(result_path + ".part", result_path)

    signal.signal(START, start)
    signal.signal(STOP, dump)
    from groundstation import cli

    return cli.main(argv)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--daemon"]:
        return _daemon(argv[1], argv[2:])
    args = flight_parser("python -m bench.tick_parts", __doc__, 8.0).parse_args(argv)
    print(table(measure(args.vehicles, args.rate, args.window)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
