"""CPU cost of the simulator per simulated vehicle (sim_bridge), measured in this process.

1. `Simulation` alone, flying (armed, OFFBOARD, setpoints at 100 Hz, mocap at the configured rate,
   1 kHz physics), with and without a scenario and a truth sink: µs per physics step, i.e. ms of
   CPU per simulated second.
2. A fleet of SimVehicles in this process (one shared physics task and telemetry scheduler:
   `sim_bridge.fleet.Fleet`; or `--separate`: N independent SimVehicles, each with its own tasks)
   driven over real UDP by a small pymavlink client in a child process (this file with `--client`)
   that waits for each HEARTBEAT, streams SET_ATTITUDE_TARGET at 100 Hz (optionally ODOMETRY at
   100 Hz as the ground station forwards it), switches to OFFBOARD, arms and climbs. Once all
   vehicles fly, this process's CPU time (time.process_time) over a window gives ms of CPU per
   vehicle per second of wall (= simulated) time.

Run: .venv/bin/python bench/sim_cost.py [--quick] [--count N] [--separate] [--json]
`run(quick) -> dict` returns the figures.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from groundstation.tui.simproc import free_udp_ports  # noqa: E402

SETPOINT_HZ = 100.0
OFFBOARD_MAIN = 6


# ------------------------------------------------------------------------------------------------
# 1. Simulation alone
# ------------------------------------------------------------------------------------------------
def _flying_simulation(config, scenario, truth: bool):
    from pymavlink.dialects.v20 import common as mavlink

    from sim_bridge.flight_controller import true_hover_thrust_norm
    from sim_bridge.simulation import Simulation

    frames: list = []
    rows: list = []
    sim = Simulation(config, scenario, truth_sink=rows.append if truth else None, mocap_sink=frames.append)
    bias = config.imu.gyro_bias_rad_s
    period_s = 1.0 / SETPOINT_HZ

    def fly(duration_s: float, thrust: float) -> None:
        end_s = sim.t_s + duration_s
        while sim.t_s < end_s - 1e-9:
            sim.on_setpoint(thrust, bias)
            sim.advance_to(sim.t_s + period_s)
        frames.clear()
        rows.clear()

    fly(1.2, 0.0)
    assert sim.command(mavlink.MAV_CMD_DO_SET_MODE, (1, OFFBOARD_MAIN, 0, 0, 0, 0, 0)) == mavlink.MAV_RESULT_ACCEPTED
    assert sim.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0)) == mavlink.MAV_RESULT_ACCEPTED
    fly(0.6, 0.65)
    fly(0.35, 0.3)
    return sim, fly, true_hover_thrust_norm(config)


def simulation_cost(seconds: float, scenario_name: str | None = None, truth: bool = False) -> dict:
    """µs of CPU per Simulation.step (= ms per simulated vehicle-second at 1 kHz), flying."""
    from sim_bridge.params import load_config
    from sim_bridge.scenario import Scenario

    config = load_config()
    scenario = Scenario.load(scenario_name) if scenario_name else None
    sim, fly, hover = _flying_simulation(config, scenario, truth)
    steps0 = sim.quad.steps
    t0 = time.process_time()
    fly(seconds, hover)
    cpu_s = time.process_time() - t0
    steps = sim.quad.steps - steps0
    assert sim.autopilot.armed and not sim.quad.on_ground
    return {
        "us_per_step": cpu_s / steps * 1e6,
        "ms_per_vehicle_s": cpu_s / (steps * sim.quad.dt_s) * 1e3,
        "steps": steps,
    }


# ------------------------------------------------------------------------------------------------
# 2. A fleet over UDP
# ------------------------------------------------------------------------------------------------
def _vehicle_configs(config, count: int, base_port: int, mocap_port: int, mocap_hz: float) -> list:
    from sim_bridge.params import override

    configs = []
    for i in range(count):
        c = override(config, "mavlink", "url", f"udpout:127.0.0.1:{base_port + i}")
        c = override(c, "mavlink", "sysid", 1 + i)
        c = override(c, "mocap", "address", f"127.0.0.1:{mocap_port}")
        c = override(c, "mocap", "body_name", f"quad{1 + i}")
        c = override(c, "mocap", "rate_hz", mocap_hz)
        configs.append(c)
    return configs


async def _fleet_cost_async(count: int, window_s: float, separate: bool, odometry: bool, mocap_hz: float) -> dict:
    from sim_bridge.params import load_config

    config = load_config()
    base = free_udp_ports(count + 1)
    mocap_port = base + count
    client = subprocess.Popen(
        [sys.executable, __file__, "--client", str(base), str(count), str(mocap_port), "--odometry" if odometry else "--no-odometry"],
        stdout=subprocess.PIPE, text=True, cwd=REPO,
    )  # fmt: skip
    try:
        line = await asyncio.to_thread(client.stdout.readline)  # the client has bound its ports
        if line.strip() != "bound":
            raise RuntimeError(f"bench client failed to start: {line!r}")
        if separate:
            from sim_bridge.vehicle import SimVehicle

            vehicles = [SimVehicle(c) for c in _vehicle_configs(config, count, base, mocap_port, mocap_hz)]
            for v in vehicles:
                await v.start()
            stop = [v.stop for v in vehicles]
        else:
            from sim_bridge.fleet import Fleet
            from sim_bridge.params import override

            cfg = override(override(config, "mavlink", "url", f"udpout:127.0.0.1:{base}"), "mocap", "address", f"127.0.0.1:{mocap_port}")
            fleet = Fleet(override(cfg, "mocap", "rate_hz", mocap_hz), count=count)
            await fleet.start()
            vehicles = fleet.vehicles
            stop = [fleet.stop]
        try:
            line = await asyncio.wait_for(asyncio.to_thread(client.stdout.readline), 30.0)
            if line.strip() != "flying":
                raise RuntimeError(f"bench client did not get the vehicles flying (see its error above): {line!r}")
            await asyncio.sleep(1.0)  # settle after the climb
            before = [dict(v.stats) for v in vehicles]
            wall0, cpu0 = time.monotonic(), time.process_time()
            await asyncio.sleep(window_s)
            wall_s, cpu_s = time.monotonic() - wall0, time.process_time() - cpu0
            flying = sum(v.sim.autopilot.armed and v.sim.autopilot.custom_mode == OFFBOARD_MAIN << 16 for v in vehicles)
            setpoint_hz = sum(v.stats["setpoints_received"] - b["setpoints_received"] for v, b in zip(vehicles, before)) / wall_s / count
            mocap_sent_hz = sum(v.stats["mocap_sent"] - b["mocap_sent"] for v, b in zip(vehicles, before)) / wall_s / count
            odometry_hz = sum(v.stats["odometry_received"] - b["odometry_received"] for v, b in zip(vehicles, before)) / wall_s / count
        finally:
            for s in stop:
                await s()
    finally:
        client.kill()
        client.wait()
    return {
        "count": count,
        "mode": "separate" if separate else "fleet",
        "odometry": odometry,
        "mocap_hz": mocap_hz,
        "flying": flying,
        "cpu_percent": 100.0 * cpu_s / wall_s,
        "ms_per_vehicle_s": cpu_s / wall_s / count * 1e3,
        "setpoint_hz": setpoint_hz,
        "odometry_hz": odometry_hz,
        "mocap_hz_measured": mocap_sent_hz,
    }


def fleet_cost(count: int = 16, window_s: float = 5.0, separate: bool = False, odometry: bool = False, mocap_hz: float = 100.0) -> dict:
    return asyncio.run(_fleet_cost_async(count, window_s, separate, odometry, mocap_hz))


# ------------------------------------------------------------------------------------------------
# The client (a child process): the ground station's MAVLink traffic, with pymavlink
# ------------------------------------------------------------------------------------------------
def _client(base: int, count: int, mocap_port: int, odometry: bool) -> None:
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    from sim_bridge.flight_controller import true_hover_thrust_norm
    from sim_bridge.params import load_config

    mavlink = mavutil.mavlink
    config = load_config()
    bias = config.imu.gyro_bias_rad_s
    hover = true_hover_thrust_norm(config)
    conns = [mavutil.mavlink_connection(f"udpin:127.0.0.1:{base + i}", source_system=255, source_component=190) for i in range(count)]
    mocap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mocap.bind(("127.0.0.1", mocap_port))
    mocap.setblocking(False)
    print("bound", flush=True)
    deadline = time.monotonic() + 20.0
    sysids = []
    for c in conns:
        hb = c.recv_match(type="HEARTBEAT", blocking=True, timeout=max(deadline - time.monotonic(), 0.1))
        assert hb is not None, "no heartbeat"
        sysids.append(hb.get_srcSystem())
    nan = float("nan")
    period_s = 1.0 / SETPOINT_HZ
    next_s = time.monotonic()

    def drain() -> None:
        for sock in [c.port for c in conns] + [mocap]:
            try:
                while True:
                    sock.recv(65535)
            except (BlockingIOError, InterruptedError):
                pass
            except OSError:
                pass

    def tick(thrust: float) -> None:
        nonlocal next_s
        for c, sysid in zip(conns, sysids):
            c.mav.set_attitude_target_send(int(time.monotonic() * 1000) & 0xFFFFFFFF, sysid, 1, 128, [1.0, 0.0, 0.0, 0.0], *bias, thrust)
            if odometry:
                c.mav.odometry_send(
                    int(time.time() * 1e6), mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, 0.0, 0.0, -1.0,
                    [1.0, 0.0, 0.0, 0.0], nan, nan, nan, nan, nan, nan, [0.0] * 21, [nan] * 21, 0,
                    mavlink.MAV_ESTIMATOR_TYPE_VISION, 100,
                )  # fmt: skip
        next_s += period_s
        time.sleep(max(next_s - time.monotonic(), 0.0))

    def stream(duration_s: float, thrust: float) -> None:
        end_s = time.monotonic() + duration_s
        while time.monotonic() < end_s:
            tick(thrust)
            drain()

    def command(c, sysid: int, command_id: int, *params: float) -> None:
        for _ in range(20):
            c.mav.command_long_send(sysid, 1, command_id, 0, *params, *([0.0] * (7 - len(params))))
            t_end = time.monotonic() + 0.5
            while time.monotonic() < t_end:
                tick(0.0)
                msg = c.recv_match(type="COMMAND_ACK", blocking=False)
                if msg is not None and msg.command == command_id:
                    assert msg.result == mavlink.MAV_RESULT_ACCEPTED, msg
                    return
        raise AssertionError(f"no ACK for {command_id} from {sysid}")

    stream(1.3, 0.0)
    for c, sysid in zip(conns, sysids):
        command(c, sysid, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, OFFBOARD_MAIN, 0)
        command(c, sysid, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    stream(0.6, 0.65)
    stream(0.35, 0.3)
    print("flying", flush=True)
    while True:
        stream(1.0, hover)


# ------------------------------------------------------------------------------------------------
def run(quick: bool) -> dict:
    """All figures as a dict (quick: shorter windows)."""
    sim_s = 5.0 if quick else 20.0
    window_s = 3.0 if quick else 8.0
    results = {
        "simulation": {
            "offboard": simulation_cost(sim_s),
            "offboard+fig4": simulation_cost(sim_s, "fig4"),
            "offboard+truth": simulation_cost(sim_s, None, truth=True),
        },
        "fleet": [fleet_cost(16, window_s)],
    }
    if not quick:
        results["fleet"].append(fleet_cost(16, window_s, odometry=True))
        results["fleet"].append(fleet_cost(1, window_s))
    return results


def _print_table(results: dict) -> None:
    print("Simulation.step, flying in OFFBOARD, 1 kHz physics, 100 Hz mocap (in process, no I/O)")
    print(f"  {'case':<18} {'us/step':>8} {'CPU ms/vehicle-s':>17}")
    for name, r in results.get("simulation", {}).items():
        print(f"  {name:<18} {r['us_per_step']:8.2f} {r['ms_per_vehicle_s']:17.2f}")
    print("SimVehicles over UDP (armed, OFFBOARD, 100 Hz SET_ATTITUDE_TARGET, default telemetry)")
    print(f"  {'mode':<9} {'N':>3} {'odometry':>8} {'mocap Hz':>8} {'flying':>6} {'CPU %':>6} {'CPU ms/vehicle-s':>17} {'sp Hz':>6}")
    for r in results.get("fleet", []):
        print(f"  {r['mode']:<9} {r['count']:3d} {'100 Hz' if r['odometry'] else 'no':>8} {r['mocap_hz_measured']:8.1f} "
              f"{r['flying']:6d} {r['cpu_percent']:6.1f} {r['ms_per_vehicle_s']:17.2f} {r['setpoint_hz']:6.1f}")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--client"]:
        _client(int(argv[1]), int(argv[2]), int(argv[3]), argv[4] == "--odometry")
        return 0
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter measurements")
    parser.add_argument("--count", type=int, help="only the fleet measurement, with N vehicles")
    parser.add_argument("--separate", action="store_true", help="with --count: N independent SimVehicles")
    parser.add_argument("--odometry", action="store_true", help="with --count: the client also sends ODOMETRY at 100 Hz")
    parser.add_argument("--mocap-rate", type=float, default=100.0, help="with --count: mocap rate (Hz)")
    parser.add_argument("--window", type=float, default=8.0, help="with --count: measuring window (s)")
    parser.add_argument("--json", action="store_true", help="print the dict as JSON too")
    args = parser.parse_args(argv)
    if args.count is not None:
        results = {"fleet": [fleet_cost(args.count, args.window, args.separate, args.odometry, args.mocap_rate)]}
    else:
        results = run(args.quick)
    _print_table(results)
    if args.json:
        print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
