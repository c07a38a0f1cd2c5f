"""What the hand feels on each of the simulator's airframes: the paper's Fig. 4 pushes flown by the
ground station (lockstep, against the simulator's physics and PX4-shaped firmware), felt M and D
fitted from the truth (as a mass-damper, and with its latency fitted apart), detection delays,
false switches, the largest body-rate command at a switch, and what the ground station identified
beside the airframe's true values. With and without the accelerometer, and with a 20 % wrong mass.

    python -m bench.felt [--out TABLE.md] [--airframes quad,small,heavy,iris] [--jerk-feedforward auto|on|off]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def fly(airframe: str, imu: bool, mass_error: float = 0.0, jerk_mode: str | None = None) -> dict:
    sys.path.insert(0, str(REPO / "tests"))
    from demo_helpers import scenario_config, true_values
    from lockstep import Lockstep
    from sim_bridge.params import load_config
    from sim_bridge.scenario import Scenario

    sim = load_config(airframe=airframe)
    cfg = scenario_config("fig4", airframe).replace("estimator", imu_fusion=imu)
    if jerk_mode is not None:
        cfg = cfg.replace("controller", jerk_feedforward=jerk_mode)
    if mass_error:
        cfg = cfg.replace("vehicle", mass_kg=sim.vehicle.mass_kg * (1 + mass_error))
    ls = Lockstep(cfg, sim, Scenario.load("fig4"))
    ls.take_off_and_settle()
    ls.run_until(ls.clock.origin_s + ls.scenario.end_s)
    ls.land()
    r = ls.report()
    ident = ls.loop.identified
    return {"airframe": airframe, "imu": imu, "mass_error": mass_error, "jerk_on": ls.loop.jerk_feedforward_on,
            "report": r, "true": true_values(sim),
            "identified": {"hover": r["hover_thrust_identified"],
                           "gain": ls.loop.thrust.gain_m_s2(ls.loop.hover_thrust),
                           "drag_xy": None if ident is None else float(np.mean(ident.drag_ns_per_m[:2]))}}


def row(f: dict) -> str:
    r, t, i = f["report"], f["true"], f["identified"]

    def n(v, fmt="{:.3f}"):
        return "n/a" if v is None else fmt.format(v)

    mass = f"{t['mass']:.2f}" + (f" (told {t['mass'] * (1 + f['mass_error']):.2f})" if f["mass_error"] else "")
    delays = ", ".join(n(d, "{:.2f}") for d in r["detect_delay_s"])
    rates = max(r["switch_max_body_rate_rad_s"] or [math.nan])
    imu = ("on" if f["imu"] else "off") + (", jerk ff" if f["jerk_on"] else "")
    return (f"| {f['airframe']} | {mass} | {imu} | {n(r['apparent_mass_kg'])} | "
            f"{n(r['apparent_damping_ns_per_m'])} | {n(r['impedance_mass_kg'])}, {n(r['impedance_damping_ns_per_m'])}, "
            f"{n(r['felt_latency_s'], '{:.2f}')} | {delays} | {r['false_switches']} | {rates:.2f} | "
            f"{n(i['hover'])} ({t['hover']:.3f}) | {n(i['gain'], '{:.1f}')} ({t['gain']:.1f}) | "
            f"{n(i['drag_xy'])} ({t['drag_xy']:.3f}) |")


HEADER = ("| airframe | mass kg | IMU | felt M (0.5) | felt D (0.5) | M, D with the latency apart, latency s | delays s (≤ 0.4) | false switches | "
          "max body rate at a switch (rad/s) | hover identified (true) | thrust gain identified (true) m/s² per unit | "
          "drag identified (true, rotor drag at hover) N·s/m |\n|---|---|---|---|---|---|---|---|---|---|---|---|")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path)
    p.add_argument("--airframes", default="quad,small,heavy,iris")
    p.add_argument("--jerk-feedforward", choices=("auto", "on", "off"),
                   help="[controller] jerk_feedforward for every flight (default: as configured, auto)")
    args = p.parse_args(argv)
    flights = []
    for name in args.airframes.split(","):
        for imu, err in ((False, 0.0), (True, 0.0), (False, 0.2)):
            f = fly(name, imu, err, args.jerk_feedforward)
            print(row(f), flush=True)
            flights.append(f)
    table = HEADER + "\n" + "\n".join(row(f) for f in flights) + "\n"
    if args.out:
        args.out.write_text(table)
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
