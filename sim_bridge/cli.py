"""`sim-vehicle`: run the simulated PX4 quadrotor until SIGINT/SIGTERM (or --duration).

Prints one line `sim-vehicle ready: ...` on stdout once its sockets are open. A bad configuration
or scenario prints one line `sim-vehicle: error: ...` on stderr and exits 2.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
import sys

from sim_bridge.params import SimConfig, SimConfigError, load_config, override
from sim_bridge.scenario import Scenario, ScenarioError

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
        "--hand", metavar="HOST:PORT",
        help="UDP port for a manual push: datagrams <3d> = force world NED (N), each held 0.2 s unless renewed",
    )  # fmt: skip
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
) -> None:
    # Imported here so that `--help` and config errors do not pay for pymavlink's import.
    from sim_bridge.vehicle import SimVehicle

    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for signum in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(signum, stop.set)
    async with SimVehicle(config, scenario, truth_log, hand_address=hand) as vehicle:
        scenario_text = scenario.name if scenario else "none"
        hand_text = ""
        if vehicle.hand_address is not None:
            hand_host, hand_port = vehicle.hand_address
            hand_text = f" hand=udp://{hand_host}:{hand_port}"
        print(
            f"sim-vehicle ready: mavlink={config.mavlink.url} sysid={vehicle.sysid} "
            f"mocap=udp://{config.mocap.address} body={config.mocap.body_name} scenario={scenario_text}{hand_text}",
            flush=True,
        )
        with contextlib.suppress(TimeoutError):  # --duration is over
            await asyncio.wait_for(stop.wait(), timeout=duration_s)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.duration is not None and args.duration <= 0:
        print(f"sim-vehicle: error: --duration must be > 0, got {args.duration}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    try:
        config, scenario = _configure(args)
    except (SimConfigError, ScenarioError) as e:
        print(f"sim-vehicle: error: {e}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    try:
        asyncio.run(_run(config, scenario, args.truth_log, args.duration, args.hand))
    except KeyboardInterrupt:  # a Ctrl-C before the signal handlers were installed
        pass
    except OSError as e:  # e.g. a --truth-log path that cannot be written, a port in use
        print(f"sim-vehicle: error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
