"""`sim-vehicle --px4 [DIR]`: PX4 SITL itself as the vehicle, started and stopped by `px4_sitl`.

Prints one line on stdout once PX4 is ready, as the built-in simulated vehicle does:

  sim-vehicle ready: px4=DIR px4-airframe=sih instance=N mavlink=udpout:127.0.0.1:14540+N sysid=1
    gcs=udp://127.0.0.1:14550 display=udp://127.0.0.1:19410+N workdir=DIR log=FILE [truth-log=FILE]

`mavlink=` is where PX4's offboard link sends (a ground station listens there with
`udpin:0.0.0.0:PORT`); `display=` is SIH's ground-truth link, recorded into `--truth-log` when given.
Runs until SIGINT/SIGTERM or `--duration`, then stops PX4 and exits 0; PX4 exiting on its own is
exit 1 with its last log line.
"""

from __future__ import annotations

import asyncio
import signal
import sys
from dataclasses import dataclass, field

from sim_bridge.px4_sitl import Px4Error, Px4Sitl, airframe

# sim-vehicle options that belong to the built-in simulator only (its physics, pushes, mocap, fleet)
SIM_ONLY_OPTIONS = ("mavlink", "config", "scenario", "mocap", "hand", "qualisys", "natnet", "signing_key",
                    "json_stats", "scenario_on", "mocap_rate", "fleet_size")
PX4_ONLY_OPTIONS = ("px4_airframe", "px4_param", "px4_instance", "px4_workdir", "px4_speed")


@dataclass
class Px4RunOptions:
    build: str  # "" = $PX4_BUILD_DIR
    airframe: str = "sih"
    params: dict[str, str] = field(default_factory=dict)
    instance: int | None = None
    workdir: str | None = None  # default: a temporary folder, removed afterwards
    truth_log: str | None = None
    duration_s: float | None = None
    speed_factor: float | None = None  # PX4_SIM_SPEED_FACTOR (SIH: its clock's rate against the host's)
    sysid: int = 1  # MAV_SYS_ID; PX4 itself would take N + 1, so every instance looks like the usual vehicle 1


def parse_params(items: list[str]) -> dict[str, str]:
    """NAME=VALUE items (from --px4-param) as a dict; Px4Error naming a malformed one."""
    params = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.isidentifier() or not value:
            raise Px4Error(f"--px4-param {item!r}: expected NAME=VALUE, e.g. COM_OF_LOSS_T=1.0")
        params[name.upper()] = value
    return params


def check_options(args, defaults) -> None:
    """Px4Error for a built-in-simulator option given with --px4, or a PX4 option without it."""
    if args.px4 is None:
        given = [name for name in PX4_ONLY_OPTIONS if getattr(args, name) != getattr(defaults, name)]
        if given:
            raise Px4Error(f"--{given[0].replace('_', '-')} needs --px4 (it configures PX4 SITL)")
        return
    given = [name for name in SIM_ONLY_OPTIONS if getattr(args, name) != getattr(defaults, name)]
    if args.count != 1 or args.first != 1 or args.stagger:
        given.append("count/--first/--stagger")
    if given:
        raise Px4Error(f"--{given[0].replace('_', '-')} is an option of the built-in simulator; "
                       f"with --px4, PX4 SITL is the vehicle")


def ready_line(px4: Px4Sitl, sysid: int, truth_log: str | None) -> str:
    p = px4.ports
    line = (f"sim-vehicle ready: px4={px4.build} px4-airframe={px4.airframe.name} instance={p.instance} "
            f"mavlink=udpout:127.0.0.1:{p.offboard_udp} sysid={sysid} gcs=udp://127.0.0.1:{p.gcs_udp}")
    if px4.airframe.is_sih:
        line += f" display=udp://127.0.0.1:{p.display_udp}"
    else:
        line += f" simulator=tcp://127.0.0.1:{p.simulator_tcp}"
    line += f" workdir={px4.workdir} log={px4.log_path}"
    return line + (f" truth-log={truth_log}" if truth_log else "")


def prepare(opts: Px4RunOptions) -> Px4Sitl:
    """The launcher for these options, checked (build folder, airframe), not started."""
    frame = airframe(opts.airframe)
    if opts.truth_log and not frame.is_sih:
        raise Px4Error(f"--truth-log: airframe {frame.name} has no ground-truth link (SIH only)")
    params = {"MAV_SYS_ID": str(opts.sysid), **opts.params}
    if opts.speed_factor is not None and not opts.speed_factor > 0:
        raise Px4Error(f"--px4-speed {opts.speed_factor}: expected a factor > 0")
    return Px4Sitl(opts.build, frame, params, opts.instance, opts.workdir, speed_factor=opts.speed_factor)


async def run(px4: Px4Sitl, opts: Px4RunOptions) -> int:
    """Start PX4, print the ready line, record the truth, wait; stop PX4. The exit code."""
    from sim_bridge.px4_truth import Px4TruthRecorder  # pymavlink: not for --help or a bad option

    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for signum in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(signum, stop.set)
    async with px4:
        recorder = None
        if opts.truth_log:
            recorder = Px4TruthRecorder(opts.truth_log, px4.ports.display_udp)
            await recorder.start()
        try:
            print(ready_line(px4, int(px4.params["MAV_SYS_ID"]), opts.truth_log), flush=True)
            exited = asyncio.create_task(_px4_exit(px4))
            stopped = asyncio.create_task(stop.wait())
            done, pending = await asyncio.wait([exited, stopped], timeout=opts.duration_s,
                                               return_when=asyncio.FIRST_COMPLETED)
            for task in pending:
                task.cancel()
            if exited in done:
                lines = px4.log_text().strip().splitlines() or ["no output"]
                print(f"sim-vehicle: error: PX4 exited with code {px4.proc.returncode}: {lines[-1]}", file=sys.stderr)
                return 1
        finally:
            if recorder is not None:
                recorder.close()
    return 0


async def _px4_exit(px4: Px4Sitl) -> None:
    while px4.running:
        await asyncio.sleep(0.2)
