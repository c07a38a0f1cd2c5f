"""What recording the control loop's inputs (STEM.inputs) costs per tick, on the control path.

The recording loop's step around a loop that answers at once (a stub with a real tick's command and
log values), so only the recording is timed: the step's inputs and answer packed, and every
FLUSH_S of ticks the batch written and flushed to a real file. The mean includes those flushes;
the p99 shows one of them. The runtime asks for the tick's log values anyway (the flight CSV),
so the recorder's own call of log_values costs nothing there and is not counted.

    python -m bench.recording [ticks]
"""

from __future__ import annotations

import gc
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from groundstation import config
from groundstation.replay.inputlog import InputLogWriter
from groundstation.replay.recorder import RecordingLoop
from groundstation.types import Command, LandedState, Pose, VehicleStatus

PERIOD_S = 0.01  # 100 Hz mocap


class _Answers:
    """A loop that answers every step at once, as a real one would have answered one of them."""

    def __init__(self):
        self.cmd = Command(0.0, 0.55, np.array([0.01, -0.02, 0.003]))
        self.values = (0.0, "position", 0.1, 0.2, -1.0, 0.0, 0.0, 0.0, 0.1, 0.2, -1.0, 0.0, 0.0, 0.0,
                       0.05, -0.02, 0.01, 0.055, 0.55, 0.01, -0.02, 0.003, 0.55, 3.2, 0.006)

    def step(self, pose, now_s, vehicle):
        return self.cmd

    def log_values(self, now_s):
        return self.values


def run(ticks: int = 20000) -> dict:
    """Mean and p99 (ms) of one tick's recording, and the bytes it writes."""
    vehicle = VehicleStatus(connected=True, armed=True, landed_state=LandedState.IN_AIR)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.inputs"
        log = InputLogWriter(path)
        loop = RecordingLoop(config.load(), log)
        object.__setattr__(loop, "_loop", _Answers())  # time the recording, not a control loop
        tick_s = np.empty(ticks)
        gc.collect()
        gc.disable()
        try:
            for i in range(ticks):
                now = i * PERIOD_S
                pose = Pose(now - 0.005, np.array([0.1, 0.2, -1.0]), np.array([1.0, 0.0, 0.0, 0.0]), "quad1", now)
                start = time.perf_counter()
                loop.step(pose, now, vehicle)
                tick_s[i] = time.perf_counter() - start
        finally:
            gc.enable()
        log.close()
        size = path.stat().st_size
    ms = tick_s * 1e3
    return {"record_mean_ms": float(ms.mean()), "record_p99_ms": float(np.percentile(ms, 99)),
            "record_bytes_per_tick": size / ticks}


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    r = run(int(argv[0]) if argv else 20000)
    print(f"recording, per tick: mean {r['record_mean_ms'] * 1e3:.2f} µs, p99 {r['record_p99_ms'] * 1e3:.2f} µs, "
          f"{r['record_bytes_per_tick']:.0f} bytes")


if __name__ == "__main__":
    main()
