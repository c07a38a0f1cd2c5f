"""`groundstation demo`: start the built-in simulated vehicle as its own process and fly it.

The two processes talk only over UDP, MAVLink 2 for the vehicle link and the simulated mocap
stream for the pose, exactly as the daemon would talk to PX4 SITL and a mocap system.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import signal
import sys
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

from groundstation import daemon, report
from groundstation.config import Config, ConfigError

SCENARIO_DIR = Path(__file__).resolve().parents[1] / "config" / "scenarios"
SETTLE_AFTER_SCENARIO_S = 6.0
TAKEOFF_ALLOWANCE_S = 8.0  # take-off, calibration and settling before the scenario clock matters
TRUTH_AFTER_LANDING_S = 0.5  # let the simulator log the disarmed vehicle before it is stopped
DEMO_STOP_TIMEOUT_S = 45.0  # after the TUI: the daemon lands (the scenario's end, or a quit) and ends


@dataclass
class DemoOptions:
    scenario: str = "fig4"
    report_path: str | None = None
    mavlink_port: int = 14540
    mocap_port: int = 15010
    sim_config: str | None = None
    json_status: bool = False
    duration_s: float | None = None  # default: the scenario's length plus take-off and settling
    link: str = "mavlink"
    mocap: str = "sim"  # which of the simulated vehicle's pose streams the ground station reads
    headless: bool = True  # False: the terminal UI when stdout is a terminal (`groundstation demo` without --headless)
    hand_port: int | None = None  # TUI: the simulated vehicle's hand port for the push keys (default: a free one)
    vehicles: int = 1  # a simulated fleet: vehicle k has sysid k, body quad<k>, ports + k − 1
    stagger_s: float = 2.0  # with a fleet: vehicle k feels the scenario's pushes (k − 1) · stagger_s later


def scenario_path(name_or_path: str) -> Path:
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.exists():
            raise ConfigError(f"scenario file not found: {path}")
        return path
    path = SCENARIO_DIR / f"{name_or_path}.toml"
    if not path.exists():
        known = ", ".join(sorted(p.stem for p in SCENARIO_DIR.glob("*.toml")))
        raise ConfigError(f"unknown scenario {name_or_path!r} (known: {known})")
    return path


def scenario_end_s(path: Path) -> float:
    """When the last push of a scenario ends (s after its time reference)."""
    with path.open("rb") as fh:
        data = tomllib.load(fh)
    pushes = data.get("push", [])
    end = max((p["start_s"] + p["duration_s"] for p in pushes), default=0.0)
    return max(end, float(data.get("duration_s", 0.0)))


@dataclass
class DemoResult:
    code: int  # the daemon's exit code
    out_dir: Path  # flight.csv, flight.events.txt, truth.csv (a fleet: flight-v<k>.*, truth_<k>.csv)
    report: dict  # a fleet: {"vehicles": [{"sysid": k, **report of vehicle k}, ...]}


VEHICLES_PER_SIM_PROCESS = 16  # a larger fleet is simulated by several processes (cores)


def sim_fleet_commands(cmd: list[str], count: int, per_process: int = VEHICLES_PER_SIM_PROCESS) -> list[list[str]]:
    """`sim-vehicle` command lines that together simulate vehicles 1..count."""
    if count == 1:
        return [cmd]
    return [cmd + ["--count", str(min(per_process, count - first + 1)), "--first", str(first),
                   "--fleet-size", str(count)] for first in range(1, count + 1, per_process)]


def _sim_pose_server(opts: DemoOptions) -> list[str]:
    """The simulated vehicle's flag that serves its pose as `--mocap qualisys|natnet` reads it."""
    if opts.mocap in ("qualisys", "natnet"):
        return [f"--{opts.mocap}", f"127.0.0.1:{opts.mocap_port}"]  # TCP for QTM; NatNet's UDP ignores the sim stream
    return []


def _demo_mocap(opts: DemoOptions) -> dict:
    """[mocap] keys for the ground station: which of the simulated vehicle's pose streams it reads."""
    if opts.mocap == "vehicle":
        return {"kind": "vehicle"}  # its own telemetry over the vehicle link
    keys = {"kind": opts.mocap, "address": f"127.0.0.1:{opts.mocap_port}"}
    if opts.mocap == "natnet":
        keys["natnet_multicast_group"] = ""  # unicast on the loopback interface
    return keys


async def _headless(cfg: Config, dopts: daemon.DaemonOptions, cmd: list[str], vehicles: int) -> int:
    """The simulators as this process's children, the daemon in this process."""
    sims = []
    try:
        for sim_cmd in sim_fleet_commands(cmd, vehicles):
            sims.append(await asyncio.create_subprocess_exec(*sim_cmd, stdout=asyncio.subprocess.PIPE))
            ready = await asyncio.wait_for(sims[-1].stdout.readline(), 20.0)
            if not ready.startswith(b"sim-vehicle ready"):
                raise ConfigError(f"simulated vehicle did not start: {ready.decode().strip()}")
            print(ready.decode().strip(), file=sys.stderr, flush=True)
        return await daemon.run(cfg, dopts)
    finally:
        await asyncio.sleep(TRUTH_AFTER_LANDING_S)
        for sim in sims:
            if sim.returncode is None:
                sim.send_signal(signal.SIGINT)
        for sim in sims:
            try:
                await asyncio.wait_for(sim.wait(), 5.0)
            except asyncio.TimeoutError:
                sim.kill()


async def _in_tui(cfg: Config, dopts: daemon.DaemonOptions, opts: DemoOptions, path: Path, out: Path) -> int | None:
    """The TUI's own daemon (`tui.daemonproc`) starts the simulated vehicle and flies the demo as
    headless; the TUI attaches to it. The daemon's exit code, or None if the operator left it flying."""
    from groundstation.control_socket import default_path
    from groundstation.tui import app as tui
    from groundstation.tui import daemonproc, simproc

    plan = simproc.plan(out, path, cfg.vehicle.sysid, f"udpin:127.0.0.1:{opts.mavlink_port}", opts.sim_config,
                        opts.mocap_port, opts.hand_port, cfg.link.signing_key_file or None,
                        extra=tuple(_sim_pose_server(opts)))
    dopts = dataclasses.replace(dopts, json_status=False, control_path=str(default_path(out, "flight")),
                                stop_on_quit=True, hand_address=plan.hand, subtitle=f"demo, scenario {path.stem}")
    child = daemonproc.start(daemonproc.Job(cfg, dopts, plan), out / "flight.daemon.txt")
    await tui.session(child.path, tui.TuiOptions(), child)
    code = await asyncio.get_running_loop().run_in_executor(None, child.wait, DEMO_STOP_TIMEOUT_S)
    if code is None:
        print(f"groundstation demo: it flies on, the report once it has landed is not written: "
              f"groundstation tui --attach {child.path}", file=sys.stderr)
    return code


async def run(cfg: Config, opts: DemoOptions) -> DemoResult:
    path = scenario_path(opts.scenario)
    fleet = opts.vehicles > 1
    if fleet and opts.mocap not in ("sim", "vehicle"):
        raise ConfigError(f"--vehicles {opts.vehicles} with --mocap {opts.mocap}: a fleet demo flies on the sim or vehicle stream")
    gs_cfg = cfg.replace("link", url=f"udpin:127.0.0.1:{opts.mavlink_port}").with_fleet(opts.vehicles)
    out = Path(cfg.log.dir) / time.strftime("demo-%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    truth = out / "truth.csv"
    duration = opts.duration_s or (scenario_end_s(path) + (opts.vehicles - 1) * opts.stagger_s
                                   + TAKEOFF_ALLOWANCE_S + SETTLE_AFTER_SCENARIO_S)
    cfg = gs_cfg.replace("mocap", **_demo_mocap(opts)).replace("log", dir=str(out))
    dopts = daemon.DaemonOptions(vehicle_url=None, link=opts.link,
                                 duration_s=duration, json_status=opts.json_status, log_stem="flight")
    if not fleet and not opts.headless and not opts.json_status and sys.stdout.isatty() and sys.stderr.isatty():
        code = await _in_tui(cfg, dopts, opts, path, out)
        if code is None:
            return DemoResult(0, out, {})
    else:
        cmd = [sys.executable, "-m", "sim_bridge.cli", "--mavlink", f"udpout:127.0.0.1:{opts.mavlink_port}",
               "--mocap", f"127.0.0.1:{opts.mocap_port}", "--scenario", str(path), "--truth-log", str(truth),
               "--sysid", str(cfg.vehicle.sysid)]
        if opts.sim_config:
            cmd += ["--config", opts.sim_config]
        if cfg.link.signing_key_file:  # the vehicle signs with the same key
            cmd += ["--signing-key", cfg.link.signing_key_file]
        if fleet:
            cmd += ["--stagger", str(opts.stagger_s)]
        code = await _headless(cfg, dopts, cmd + _sim_pose_server(opts), opts.vehicles)
    if fleet:
        reports = [{"sysid": c.vehicle.sysid, **report.evaluate(out / f"flight-v{c.vehicle.sysid}.csv",
                                                                 out / f"truth_{k}.csv", path, c)}
                   for k, c in enumerate(cfg.fleet(), 1)]
        result = {"vehicles": reports}
        print(report.fleet_table(reports), flush=True)
    else:
        result = report.evaluate(out / "flight.csv", truth, path, cfg)
        print(report.summary(result), flush=True)
    if opts.report_path:
        Path(opts.report_path).write_text(json.dumps(result, indent=2) + "\n")
        print(f"report: {opts.report_path}", file=sys.stderr)
    return DemoResult(code, out, result)
