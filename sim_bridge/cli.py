"""`sim-vehicle`: run the simulated PX4 quadrotor until SIGINT/SIGTERM (or --duration).

Prints one line `sim-vehicle ready: ...` on stdout once its sockets are open (with --json-stats, then
one JSON object a second: its MAVLink socket, autopilot state and counters). A bad configuration,
scenario or signing key prints one line `sim-vehicle: error: ...` on stderr and exits 2.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import signal
import sys

from sim_bridge.params import SimConfig, SimConfigError, load_config, override
from sim_bridge.scenario import Scenario, ScenarioError
from sim_bridge.signing import read_key

EXIT_CONFIG_ERROR = 2


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sim-vehicle", description="Simulated PX4 quadrotor speaking MAVLink 2 over UDP.")
    parser.add_argument("--mavlink", metavar="URL", help="pymavlink URL (default from config: udpout:127.0.0.1:14540)")
    parser.add_argument("--config", metavar="FILE", help="toml file overriding keys of config/sim_vehicle.toml")
    parser.add_argument("--scenario", metavar="NAME|FILE", help="pushes to apply (config/scenarios/NAME.toml); default none")
    parser.add_argument("--mocap", metavar="HOST:PORT", help="where the mocap datagrams go (default from config)")
    parser.add_argument("--truth-log", metavar="FILE", help="write the ground-truth CSV here")
    parser.add_argument("--sysid", type=int, metavar="N", help="MAVLink system id (default from config: 1)")
    parser.add_argument("--duration", type=float, metavar="S", help="exit after S seconds")
    parser.add_argument(
        "--signing-key", metavar="FILE",
        help="MAVLink 2 signing key (32 bytes, mode 0600): sign everything, obey only frames signed with it",
    )  # fmt: skip
    parser.add_argument("--json-stats", action="store_true", help="after the ready line, print one JSON stats object per second")
    parser.add_argument(
        "--hand", metavar="HOST:PORT",
        help="UDP port for a manual push: datagrams <3d> = force world NED (N), each held 0.2 s unless renewed",
    )  # fmt: skip
    parser.add_argument("--qualisys", metavar="HOST:PORT", help="also serve the mocap pose as a Qualisys QTM RT server (TCP)")
    parser.add_argument("--natnet", metavar="HOST:PORT", help="also serve the mocap pose as an OptiTrack NatNet 3.1 server (UDP command port, unicast)")
    return parser


def _configure(args: argparse.Namespace) -> tuple[SimConfig, Scenario | None]:
    config = load_config(args.config)
    if args.mavlink is not None:
        config = override(config, "mavlink", "url", args.mavlink)
    if args.mocap is not None:
        config = override(config, "mocap", "address", args.mocap)
    if args.sysid is not None:
        config = override(config, "mavlink", "sysid", args.sysid)
    scenario = Scenario.load(args.scenario) if args.scenario else None
    if args.hand is not None:
        _check_address("--hand", args.hand)
    for option in ("qualisys", "natnet"):
        if getattr(args, option) is not None:
            _check_address(f"--{option}", getattr(args, option))
    return config, scenario


def _check_address(option: str, address: str) -> None:
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit() or int(port) > 65535:
        raise SimConfigError(f"{option} {address!r}: expected HOST:PORT")


async def _run(
    config: SimConfig,
    scenario: Scenario | None,
    truth_log: str | None,
    duration_s: float | None,
    hand: str | None = None,
    qualisys: str | None = None,
    natnet: str | None = None,
    *,
    signing_key: bytes | None = None,
    json_stats: bool = False,
) -> None:
    # Imported here so that `--help` and config errors do not pay for pymavlink's import.
    from sim_bridge.vehicle import SimVehicle

    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for signum in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(signum, stop.set)
    vehicle = SimVehicle(config, scenario, truth_log, hand_address=hand)
    vehicle.pose_servers.extend(_pose_servers(config, qualisys, natnet))
    vehicle.signing_key = signing_key
    async with vehicle:
        scenario_text = scenario.name if scenario else "none"
        hand_text = ""
        if vehicle.hand_address is not None:
            hand_host, hand_port = vehicle.hand_address
            hand_text = f" hand=udp://{hand_host}:{hand_port}"
        for server in vehicle.pose_servers:
            host, port = server.address
            hand_text += f" {server.KIND}={server.SCHEME}://{host}:{port}"
        if signing_key is not None:
            hand_text += " signing=on"
        print(
            f"sim-vehicle ready: mavlink={config.mavlink.url} sysid={vehicle.sysid} "
            f"mocap=udp://{config.mocap.address} body={config.mocap.body_name} scenario={scenario_text}{hand_text}",
            flush=True,
        )
        stats_task = asyncio.create_task(_print_stats(vehicle)) if json_stats else None
        with contextlib.suppress(TimeoutError):  # --duration is over
            await asyncio.wait_for(stop.wait(), timeout=duration_s)
        if stats_task is not None:
            stats_task.cancel()


async def _print_stats(vehicle) -> None:
    host, port = vehicle.local_address
    while True:
        autopilot = vehicle.sim.autopilot
        status = {
            "t_s": round(vehicle.sim.t_s, 3), "mavlink_local": f"{host}:{port}", "armed": autopilot.armed,
            "custom_mode": autopilot.custom_mode, "landed_state": autopilot.landed_state,
            "position_ned_m": [round(float(v), 4) for v in vehicle.sim.quad.position_ned_m], "stats": vehicle.stats,
        }  # fmt: skip
        print(json.dumps(status), flush=True)
        await asyncio.sleep(1.0)


def _pose_servers(config: SimConfig, qualisys: str | None, natnet: str | None) -> list:
    from sim_bridge.mocap_servers import NatNetServer, QualisysServer, parse_host_port

    servers: list = []
    if qualisys is not None:
        servers.append(QualisysServer(*parse_host_port("--qualisys", qualisys), config.mocap.body_name, config.mocap.rate_hz))
    if natnet is not None:
        servers.append(NatNetServer(*parse_host_port("--natnet", natnet), config.mocap.body_name))
    return servers


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.duration is not None and args.duration <= 0:
        print(f"sim-vehicle: error: --duration must be > 0, got {args.duration}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    try:
        config, scenario = _configure(args)
        key = read_key(args.signing_key) if args.signing_key is not None else None
    except (SimConfigError, ScenarioError) as e:
        print(f"sim-vehicle: error: {e}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    try:
        asyncio.run(_run(config, scenario, args.truth_log, args.duration, args.hand, args.qualisys, args.natnet, signing_key=key, json_stats=args.json_stats))
    except KeyboardInterrupt:  # a Ctrl-C before the signal handlers were installed
        pass
    except OSError as e:  # e.g. a --truth-log path that cannot be written, a port in use
        print(f"sim-vehicle: error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
