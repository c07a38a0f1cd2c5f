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
    return config, scenario


async def _run(config: SimConfig, scenario: Scenario | None, truth_log: str | None, duration_s: float | None) -> None:
    # Imported here so that `--help` and config errors do not pay for pymavlink's import.
    from sim_bridge.vehicle import SimVehicle

    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for signum in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(signum, stop.set)
    async with SimVehicle(config, scenario, truth_log) as vehicle:
        scenario_text = scenario.name if scenario else "none"
        print(
            f"sim-vehicle ready: mavlink={config.mavlink.url} sysid={vehicle.sysid} "
            f"mocap=udp://{config.mocap.address} body={config.mocap.body_name} scenario={scenario_text}",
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
        asyncio.run(_run(config, scenario, args.truth_log, args.duration))
    except KeyboardInterrupt:  # a Ctrl-C before the signal handlers were installed
        pass
    except OSError as e:  # e.g. a --truth-log path that cannot be written, a port in use
        print(f"sim-vehicle: error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
