"""`sim-vehicle`: run the simulated PX4 quadrotor (or, with --count, several) until SIGINT/SIGTERM
(or --duration).

The vehicle is an airframe profile (`--airframe NAME|FILE`, `--list-airframes`; sim_bridge.airframes).
Prints one line `sim-vehicle ready: ...` on stdout once its sockets are open (with --json-stats, then
one JSON object a second per vehicle: its MAVLink socket, autopilot state and counters). A bad
configuration, scenario, option or signing key prints one line `sim-vehicle: error: ...` on stderr
and exits 2. Fleets: sim_bridge/fleet.py says what vehicle k gets (sysid, ports, body, spawn point).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import signal
import sys
from pathlib import Path

from sim_bridge import airframes
from sim_bridge.airframes import DEFAULT_AIRFRAME
from sim_bridge.params import SimConfig, SimConfigError, load_config, override
from sim_bridge.scenario import Scenario, ScenarioError
from sim_bridge.signing import read_key

EXIT_CONFIG_ERROR = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, as every other start-up error
        print(f"sim-vehicle: error: {message}", file=sys.stderr)
        sys.exit(EXIT_CONFIG_ERROR)


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="sim-vehicle", description="Simulated PX4 quadrotor speaking MAVLink 2 over UDP.")
    parser.add_argument("--mavlink", metavar="URL", help="pymavlink URL (default from config: udpout:127.0.0.1:14540)")
    parser.add_argument(
        "--config", metavar="FILE", help="toml file overriding keys of config/sim_vehicle.toml and of the airframe"
    )
    parser.add_argument(
        "--airframe", metavar="NAME|FILE",
        help=f"airframe profile (config/airframes/NAME.toml, or a .toml file); default from config: {DEFAULT_AIRFRAME}",
    )  # fmt: skip
    parser.add_argument("--list-airframes", action="store_true", help="print the airframe profiles, one per line, and exit")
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
    fleet = parser.add_argument_group("several vehicles in this process (a fleet, or a part of one)")
    fleet.add_argument("--count", type=int, default=1, metavar="N", help="N vehicles in this process (default 1)")
    fleet.add_argument("--first", type=int, default=1, metavar="K", help="their vehicle numbers are K..K+N-1 (default 1)")
    fleet.add_argument(
        "--fleet-size", type=int, metavar="T",
        help="vehicles in the whole fleet, over all processes (default K+N-1): sets body names and the spawn grid",
    )  # fmt: skip
    fleet.add_argument("--scenario-on", metavar="LIST", help="apply --scenario only to these vehicle numbers (comma-separated)")
    fleet.add_argument("--stagger", type=float, default=0.0, metavar="S", help="run vehicle k's scenario (k-1)*S seconds later")
    parser.add_argument("--mocap-rate", type=float, metavar="HZ", help="mocap frames per second (overrides [mocap] rate_hz)")
    px4 = parser.add_argument_group(
        "PX4 SITL as the vehicle instead (docs/px4.md): SIH's own physics, or with --airframe this simulator's, "
        "which PX4 flies as its HIL simulator (with --scenario, --mocap, --hand, --truth-log, --config)")
    px4.add_argument(
        "--px4", nargs="?", const="", metavar="DIR",
        help="run PX4 SITL from this build folder (PX4-Autopilot/build/px4_sitl_default; without DIR: $PX4_BUILD_DIR)",
    )  # fmt: skip
    px4.add_argument("--px4-airframe", metavar="NAME",
                     help="PX4's airframe: sih (default), none_iris (default with --airframe), or MODEL:AUTOSTART[:SIMULATOR]")
    px4.add_argument("--px4-param", action="append", default=[], metavar="NAME=VALUE", help="a PX4 parameter (repeatable)")
    px4.add_argument("--px4-instance", type=int, metavar="N", help="PX4 instance number 0..9 (default: the first free one from 9 down)")
    px4.add_argument("--px4-workdir", metavar="DIR", help="PX4's working folder, kept (default: a temporary one, removed)")
    px4.add_argument("--px4-speed", type=float, metavar="FACTOR", help="PX4_SIM_SPEED_FACTOR: SIH's clock rate against the host's (default 1)")
    return parser


def _configure(args: argparse.Namespace) -> tuple[SimConfig, Scenario | None]:
    config = load_config(args.config, airframe=args.airframe)
    if args.mavlink is not None:
        config = override(config, "mavlink", "url", args.mavlink)
    if args.mocap is not None:
        config = override(config, "mocap", "address", args.mocap)
    if args.sysid is not None:
        config = override(config, "mavlink", "sysid", args.sysid)
    if args.mocap_rate is not None:
        config = override(config, "mocap", "rate_hz", args.mocap_rate)
    scenario = Scenario.load(args.scenario) if args.scenario else None
    if args.hand is not None:
        _check_address("--hand", args.hand)
    for option in ("qualisys", "natnet"):
        if getattr(args, option) is not None:
            _check_address(f"--{option}", getattr(args, option))
    from sim_bridge.fleet import check_layout, parse_vehicle_list

    args.scenario_on = parse_vehicle_list(args.scenario_on) if args.scenario_on is not None else None
    check_layout(config, args.count, args.first, args.fleet_size, scenario, args.scenario_on, args.stagger, args.hand)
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
    count: int = 1,
    first: int = 1,
    fleet_size: int | None = None,
    scenario_on: list[int] | None = None,
    stagger_s: float = 0.0,
) -> None:
    # Imported here so that `--help` and config errors do not pay for pymavlink's import.
    from sim_bridge.fleet import Fleet

    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for signum in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(signum, stop.set)
    fleet = Fleet(
        config, scenario, count=count, first=first, fleet_size=fleet_size, scenario_on=scenario_on,
        stagger_s=stagger_s, truth_log=truth_log, hand=hand, signing_key=signing_key,
    )  # fmt: skip
    fleet.pose_servers.extend(_pose_servers(config, fleet.body_names, qualisys, natnet))
    async with fleet:
        print(_ready_line(fleet, config, scenario, signing_key is not None), flush=True)
        stats_task = asyncio.create_task(_print_stats(fleet)) if json_stats else None
        with contextlib.suppress(TimeoutError):  # --duration is over
            await asyncio.wait_for(stop.wait(), timeout=duration_s)
        if stats_task is not None:
            stats_task.cancel()


def _ready_line(fleet, config: SimConfig, scenario: Scenario | None, signed: bool) -> str:
    scenario_text = scenario.name if scenario else "none"
    v = config.vehicle
    # the airframe, and what a user would weigh and measure of it (a demo tells the ground station)
    airframe = (f"{Path(v.airframe).stem} mass_kg={v.mass_kg:g} "
                f"inertia_kg_m2={','.join(f'{i:g}' for i in v.inertia_kg_m2)}")
    extra = ""
    hand_ports = [v.hand_address for v in fleet.vehicles if v.hand_address is not None]
    for server in fleet.pose_servers:
        host, port = server.address
        extra += f" {server.KIND}={server.SCHEME}://{host}:{port}"
    if signed:
        extra += " signing=on"
    if fleet.fleet_size == 1:  # exactly as for a single vehicle
        vehicle = fleet.vehicles[0]
        if hand_ports:
            extra = f" hand=udp://{hand_ports[0][0]}:{hand_ports[0][1]}" + extra
        return (
            f"sim-vehicle ready: mavlink={config.mavlink.url} sysid={vehicle.sysid} "
            f"mocap=udp://{config.mocap.address} body={config.mocap.body_name} airframe={airframe} "
            f"scenario={scenario_text}{extra}"
        )
    first, last = fleet.vehicles[0], fleet.vehicles[-1]
    if hand_ports:
        ports = [port for _, port in hand_ports]
        consecutive = ports == list(range(ports[0], ports[0] + len(ports)))
        shown = f"{ports[0]}(+k-{fleet.first})" if consecutive and len(ports) > 1 else ",".join(map(str, ports))
        extra = f" hand=udp://{hand_ports[0][0]}:{shown}" + extra
    if scenario is not None and fleet.scenario_on is not None:
        scenario_text += f" scenario-on={','.join(map(str, fleet.scenario_on))}"
    if scenario is not None and fleet.stagger_s:
        scenario_text += f" stagger={fleet.stagger_s:g}"
    return (
        f"sim-vehicle ready: count={fleet.count} first={fleet.first} fleet={fleet.fleet_size} "
        f"sysids={first.sysid}-{last.sysid} mavlink={first.config.mavlink.url}(+k-{fleet.first}) "
        f"mocap=udp://{config.mocap.address} bodies={first.body_name}..{last.body_name} airframe={airframe} "
        f"scenario={scenario_text}{extra}"
    )


async def _print_stats(fleet) -> None:
    several = fleet.fleet_size > 1
    while True:
        fleet.runner.sync_all()
        for vehicle in fleet.vehicles:
            host, port = vehicle.local_address
            autopilot = vehicle.sim.autopilot
            status = {
                "t_s": round(vehicle.sim.t_s, 3), "mavlink_local": f"{host}:{port}", "armed": autopilot.armed,
                "custom_mode": autopilot.custom_mode, "landed_state": autopilot.landed_state,
                "position_ned_m": [round(float(v), 4) for v in vehicle.sim.quad.position_ned_m], "stats": vehicle.stats,
            }  # fmt: skip
            if several:
                status["sysid"] = vehicle.sysid
                status["body"] = vehicle.body_name
            print(json.dumps(status), flush=True)
        await asyncio.sleep(1.0)


def _pose_servers(config: SimConfig, body_names: list[str], qualisys: str | None, natnet: str | None) -> list:
    """The pose servers asked for, serving every body of this process in one frame."""
    from sim_bridge.mocap_servers import NatNetServer, QualisysServer, parse_host_port

    servers: list = []
    if qualisys is not None:
        servers.append(QualisysServer(*parse_host_port("--qualisys", qualisys), body_names, config.mocap.rate_hz))
    if natnet is not None:
        servers.append(NatNetServer(*parse_host_port("--natnet", natnet), body_names))
    return servers


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.list_airframes:
        print("\n".join(airframes.names()))
        return 0
    if args.duration is not None and args.duration <= 0:
        print(f"sim-vehicle: error: --duration must be > 0, got {args.duration}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    from sim_bridge import px4_run
    from sim_bridge.px4_sitl import Px4Error

    try:
        px4_run.check_options(args, _parser().parse_args([]))
        if args.px4 is not None:
            return _run_px4(args)
    except Px4Error as e:
        print(f"sim-vehicle: error: {e}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    try:
        config, scenario = _configure(args)
        key = read_key(args.signing_key) if args.signing_key is not None else None
    except (SimConfigError, ScenarioError) as e:
        print(f"sim-vehicle: error: {e}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    try:
        asyncio.run(
            _run(
                config, scenario, args.truth_log, args.duration, args.hand, args.qualisys, args.natnet,
                signing_key=key, json_stats=args.json_stats, count=args.count, first=args.first,
                fleet_size=args.fleet_size, scenario_on=args.scenario_on, stagger_s=args.stagger,
            )
        )  # fmt: skip
    except KeyboardInterrupt:  # a Ctrl-C before the signal handlers were installed
        pass
    except OSError as e:  # e.g. a --truth-log path that cannot be written, a port in use
        print(f"sim-vehicle: error: {e}", file=sys.stderr)
        return 1
    return 0


def _run_px4(args: argparse.Namespace) -> int:
    from sim_bridge import px4_run
    from sim_bridge.px4_sitl import Px4Error

    opts = px4_run.Px4RunOptions(
        build=args.px4, airframe=args.px4_airframe, params=px4_run.parse_params(args.px4_param),
        instance=args.px4_instance, workdir=args.px4_workdir, truth_log=args.truth_log, duration_s=args.duration,
        sysid=args.sysid or 1, speed_factor=args.px4_speed, sim_airframe=args.airframe, sim_config=args.config,
        scenario=args.scenario, mocap=args.mocap, mocap_rate_hz=args.mocap_rate, hand=args.hand,
    )  # fmt: skip
    try:
        if args.hand is not None:
            _check_address("--hand", args.hand)
        prepared = px4_run.prepare(opts)  # a bad option up to here (exit 2); from here a failed start (1)
    except (SimConfigError, ScenarioError) as e:
        print(f"sim-vehicle: error: {e}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    try:
        return asyncio.run(px4_run.run(prepared, opts))
    except Px4Error as e:
        print(f"sim-vehicle: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # a Ctrl-C before the signal handlers were installed (PX4 is stopped by then)
        return 0
    except OSError as e:  # e.g. a --truth-log path that cannot be written, the simulator's port taken
        print(f"sim-vehicle: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
