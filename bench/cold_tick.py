"""What an idle CPU costs a tick: ControlLoop.step back to back, and after a sleep as long as the
daemon's CPU idles between two 200 Hz mocap frames, alternating in one process
(bench.ukf.loop_step_cost on its injected-clock flight; medians of each run's 1500 timed steps).

    python -m bench.cold_tick [pairs] [idle_ms]
"""

from __future__ import annotations

import sys

from bench.ukf import loop_step_cost


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    pairs = int(argv[0]) if argv else 3
    idle_ms = float(argv[1]) if len(argv) > 1 else 4.5
    hot, cold = [], []
    for i in range(pairs):
        order = ((hot, 0.0), (cold, idle_ms * 1e-3)) if i % 2 == 0 else ((cold, idle_ms * 1e-3), (hot, 0.0))
        for runs, idle_s in order:
            runs.append(loop_step_cost(1500, seed=i, idle_s=idle_s)["loop_median_ms"] * 1e3)
    print(f"ControlLoop.step, median µs of 1500 steps, {pairs} runs each, alternating")
    print("back to back        " + "  ".join(f"{v:6.1f}" for v in hot))
    print(f"after {idle_ms:g} ms idle    " + "  ".join(f"{v:6.1f}" for v in cold))
    print(f"ratio of medians    {sorted(cold)[len(cold) // 2] / sorted(hot)[len(hot) // 2]:.2f}")


if __name__ == "__main__":
    main()
