"""`sim-vehicle --px4 [DIR]`: PX4 SITL itself as the vehicle, started and stopped by `px4_sitl`.

Two ways, one line on stdout once PX4 is ready, as the built-in simulated vehicle prints:

- PX4's own physics (SIH, `--px4-airframe sih`, the default without `--airframe`):

  sim-vehicle ready: px4=DIR px4-airframe=sih instance=N mavlink=udpout:127.0.0.1:14540+N sysid=1
    gcs=udp://127.0.0.1:14550 display=udp://127.0.0.1:19410+N workdir=DIR log=FILE [truth-log=FILE]

  `display=` is SIH's ground-truth link, recorded into `--truth-log` when given.
- This project's physics (`--airframe NAME`, PX4 airframe none_iris = 10016 by default): PX4 flies
  it through its simulator_mavlink protocol (sim_bridge.hil: the HIL simulator listens on TCP
  4560+N before PX4 starts), with the scenario, the hand port, the mocap stream and the truth log
  of the built-in simulator, PX4's parameters for a mocap lab (px4_sitl.MOCAP_LAB_PARAMS; not with
  HIL_GPS on) and PX4's defaults otherwise:

  sim-vehicle ready: px4=DIR px4-airframe=none_iris instance=N mavlink=udpout:127.0.0.1:14540+N sysid=1
    gcs=udp://127.0.0.1:14550 simulator=tcp://127.0.0.1:4560+N airframe=iris scenario=NAME
    mocap=udp://HOST:PORT body=quad1 [hand=udp://HOST:PORT] workdir=DIR log=FILE [truth-log=FILE]

`mavlink=` is where PX4's offboard link sends (a ground station listens there with
`udpin:0.0.0.0:PORT`). Runs until SIGINT/SIGTERM or `--duration`, then stops PX4 (the HIL clock
stepping on while it shuts down) and exits 0; PX4 exiting on its own is exit 1 with its last log
line. With `--airframe`, the HIL simulator's counters go to stderr at the end (one line).
"""

from __future__ import annotations

import asyncio
import signal
import sys
from dataclasses import dataclass, field
from pathlib import Path

from sim_bridge.px4_sitl import MOCAP_LAB_PARAMS, Px4Error, Px4Sitl, airframe

# sim-vehicle options of the built-in simulator that PX4 flying our physics (--airframe) also takes
HIL_OPTIONS = ("config", "scenario", "mocap", "hand", "mocap_rate")
# ... and those of the built-in simulator only (its MAVLink endpoint, pose servers, fleet)
SIM_ONLY_OPTIONS = ("mavlink", "qualisys", "natnet", "signing_key", "json_stats", "scenario_on", "fleet_size")
PX4_ONLY_OPTIONS = ("px4_airframe", "px4_param", "px4_instance", "px4_workdir", "px4_speed")
HIL_PX4_AIRFRAME = "none_iris"


@dataclass
class Px4RunOptions:
    build: str  # "" = $PX4_BUILD_DIR
    airframe: str | None = None  # PX4's; default sih, or none_iris with sim_airframe
    params: dict[str, str] = field(default_factory=dict)
    instance: int | None = None
    workdir: str | None = None  # default: a temporary folder, removed afterwards
    truth_log: str | None = None
    duration_s: float | None = None
    speed_factor: float | None = None  # PX4_SIM_SPEED_FACTOR (SIH: its clock's rate against the host's)
    sysid: int = 1  # MAV_SYS_ID; PX4 itself would take N + 1, so every instance looks like the usual vehicle 1
    sim_airframe: str | None = None  # --airframe: this project's physics, flown by PX4 (HIL)
    sim_config: str | None = None
    scenario: str | None = None
    mocap: str | None = None  # HOST:PORT of the mocap stream
    mocap_rate_hz: float | None = None
    hand: str | None = None


@dataclass
class Prepared:
    """The launcher, and with --airframe the physics it flies."""

    px4: Px4Sitl
    config: object | None = None  # sim_bridge.params.SimConfig
    scenario: object | None = None  # sim_bridge.scenario.Scenario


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
    if args.airframe is None:
        given += [name for name in HIL_OPTIONS if getattr(args, name) != getattr(defaults, name)]
    if given:
        raise Px4Error(f"--{given[0].replace('_', '-')} is an option of the built-in simulator; "
                       f"with --px4, PX4 SITL is the vehicle" + ("" if args.airframe else " (and with --airframe, "
                                                                  "PX4 flies the built-in simulator's physics)"))


def ready_line(px4: Px4Sitl, sysid: int, truth_log: str | None, hil=None, scenario=None) -> str:
    p = px4.ports
    line = (f"sim-vehicle ready: px4={px4.build} px4-airframe={px4.airframe.name} instance={p.instance} "
            f"mavlink=udpout:127.0.0.1:{p.offboard_udp} sysid={sysid} gcs=udp://127.0.0.1:{p.gcs_udp}")
    if px4.airframe.is_sih:
        line += f" display=udp://127.0.0.1:{p.display_udp}"
    else:
        line += f" simulator=tcp://127.0.0.1:{p.simulator_tcp}"
    if hil is not None:
        mocap = hil.config.mocap
        v = hil.config.vehicle  # the airframe, and what a user would weigh of it (as sim-vehicle's own line)
        line += (f" airframe={Path(v.airframe).stem} mass_kg={v.mass_kg:g}"
                 f" inertia_kg_m2={','.join(f'{i:g}' for i in v.inertia_kg_m2)}"
                 f" scenario={scenario.name if scenario else 'none'}"
                 f" mocap=udp://{mocap.address} body={mocap.body_name}")
        if hil.hand_address is not None:
            line += f" hand=udp://{hil.hand_address[0]}:{hil.hand_address[1]}"
    line += f" workdir={px4.workdir} log={px4.log_path}"
    return line + (f" truth-log={truth_log}" if truth_log else "")


def prepare(opts: Px4RunOptions) -> Prepared:
    """The launcher for these options, checked (build folder, airframes, the physics' config and
    scenario), not started. Px4Error, SimConfigError or ScenarioError for a bad one."""
    hil = opts.sim_airframe is not None
    frame = airframe(opts.airframe or (HIL_PX4_AIRFRAME if hil else "sih"))
    if hil and frame.is_sih:
        raise Px4Error(f"--airframe {opts.sim_airframe} with --px4-airframe {frame.name}: SIH flies its own physics; "
                       f"PX4 flies ours with an airframe that waits for a simulator (e.g. {HIL_PX4_AIRFRAME})")
    if opts.truth_log and not frame.is_sih and not hil:
        raise Px4Error(f"--truth-log: airframe {frame.name} has no ground-truth link (SIH only, or --airframe)")
    if opts.speed_factor is not None and not opts.speed_factor > 0:
        raise Px4Error(f"--px4-speed {opts.speed_factor}: expected a factor > 0")
    if hil and opts.speed_factor is not None:
        raise Px4Error("--px4-speed with --airframe: the HIL simulator's clock is the wall clock")
    config = scenario = None
    params = {"MAV_SYS_ID": str(opts.sysid)}
    if hil:
        from sim_bridge.params import load_config, override
        from sim_bridge.scenario import Scenario

        config = load_config(opts.sim_config, airframe=opts.sim_airframe)
        if opts.mocap is not None:
            config = override(config, "mocap", "address", opts.mocap)
        if opts.mocap_rate_hz is not None:
            config = override(config, "mocap", "rate_hz", opts.mocap_rate_hz)
        scenario = Scenario.load(opts.scenario) if opts.scenario else None
        if config.hil.gps_rate_hz == 0:
            params.update({name: str(value) for name, value in MOCAP_LAB_PARAMS.items()})
    params.update(opts.params)
    px4 = Px4Sitl(opts.build, frame, params, opts.instance, opts.workdir, speed_factor=opts.speed_factor)
    return Prepared(px4, config, scenario)


async def run(prepared: Prepared, opts: Px4RunOptions) -> int:
    """Start PX4 (and our physics for it), print the ready line, record the truth, wait; stop PX4.
    The exit code."""
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for signum in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(signum, stop.set)
    if prepared.config is not None:
        return await _run_hil(prepared, opts, stop)
    from sim_bridge.px4_truth import Px4TruthRecorder  # pymavlink: not for --help or a bad option

    px4 = prepared.px4
    async with px4:
        recorder = None
        if opts.truth_log:
            recorder = Px4TruthRecorder(opts.truth_log, px4.ports.display_udp)
            await recorder.start()
        try:
            print(ready_line(px4, int(px4.params["MAV_SYS_ID"]), opts.truth_log), flush=True)
            return await _wait(px4, opts, stop)
        finally:
            if recorder is not None:
                recorder.close()


async def _run_hil(prepared: Prepared, opts: Px4RunOptions, stop: asyncio.Event) -> int:
    from sim_bridge.hil import HilSimulator  # pymavlink: not for --help or a bad option

    px4 = prepared.px4
    ports = px4.reserve()  # the simulator listens on 4560+N before PX4 starts
    hil = HilSimulator(prepared.config, prepared.scenario, port=ports.simulator_tcp, truth_log_path=opts.truth_log,
                       hand_address=opts.hand, status_port=ports.display_udp)
    px4.before_stop.append(hil.release_lockstep)  # PX4 needs its clock to shut down
    try:
        await hil.start()
        async with px4:
            print(ready_line(px4, int(px4.params["MAV_SYS_ID"]), opts.truth_log, hil, prepared.scenario), flush=True)
            return await _wait(px4, opts, stop)
    finally:
        await px4.stop()  # stopped already, or never started: then the reserved instance is released
        if hil.connected.is_set():
            print(f"sim-vehicle: {hil.summary()}", file=sys.stderr, flush=True)
        await hil.stop()


async def _wait(px4: Px4Sitl, opts: Px4RunOptions, stop: asyncio.Event) -> int:
    """Until SIGINT/SIGTERM or the duration (0), or PX4 exits on its own (1)."""
    exited = asyncio.create_task(_px4_exit(px4))
    stopped = asyncio.create_task(stop.wait())
    done, pending = await asyncio.wait([exited, stopped], timeout=opts.duration_s, return_when=asyncio.FIRST_COMPLETED)
    for task in pending:
        task.cancel()
    if exited in done:
        lines = px4.log_text().strip().splitlines() or ["no output"]
        print(f"sim-vehicle: error: PX4 exited with code {px4.proc.returncode}: {lines[-1]}", file=sys.stderr)
        return 1
    return 0


async def _px4_exit(px4: Px4Sitl) -> None:
    while px4.running:
        await asyncio.sleep(0.2)
