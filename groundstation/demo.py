"""`groundstation demo`: start the built-in simulated vehicle as its own process and fly it.

The two processes talk only over UDP, MAVLink 2 for the vehicle link and the simulated mocap
stream for the pose, exactly as the daemon would talk to PX4 SITL and a mocap system.
With `--px4 [DIR]` the vehicle is PX4 SITL (`sim-vehicle --px4`, docs/px4.md):
- alone, PX4's SIH quadrotor: it flies on PX4's own estimate (`--mocap vehicle`), hovers for
  PX4_HOVER_S (SIH takes no pushes) and the report is measured against SIH's ground truth;
- with `--airframe NAME`, real PX4 firmware flying the built-in simulator's physics of that airframe
  (sim_bridge.hil): the scenario's pushes, the simulated mocap stream (forwarded to PX4 as
  ODOMETRY) and the truth log as without PX4, so the report is the same one.
`--airframe NAME` (with or without PX4) also gives the ground station the airframe's true mass,
as a user who weighed their vehicle would (unless `--set vehicle.mass_kg` says otherwise).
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
AIRFRAME_DIR = Path(__file__).resolve().parents[1] / "config" / "airframes"  # the simulator's profiles
SETTLE_AFTER_SCENARIO_S = 6.0
TAKEOFF_ALLOWANCE_S = 12.0  # take-off, calibration, identification and settling before the scenario clock matters
TRUTH_AFTER_LANDING_S = 0.5  # let the simulator log the disarmed vehicle before it is stopped
PX4_HOVER_S = 30.0  # --px4: the hold the flight is measured on
PX4_READY_TIMEOUT_S = 90.0  # PX4 boots in ~5 s; a busy 2-core machine takes longer
SIM_STOP_TIMEOUT_S = 10.0  # sim-vehicle --px4 stops PX4 (SIGTERM, then SIGKILL after 5 s) before it exits
DEMO_STOP_TIMEOUT_S = 45.0  # after the TUI: the daemon lands (the scenario's end, or a quit) and ends


@dataclass
class DemoOptions:
    scenario: str | None = None  # default: fig4 (none with px4)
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
    px4: str | None = None  # PX4 SITL (SIH) from this build folder instead ("" = $PX4_BUILD_DIR)
    airframe: str | None = None  # the simulated airframe (sim-vehicle --airframe); with px4: PX4 flies it (HIL)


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


def scenario_ground_station(cfg: Config, path: Path) -> Config:
    """`cfg` with what a scenario asks of the ground station (its [ground_station.SECTION] tables,
    e.g. the desired trajectory), where the user has not set those keys; validated as any config."""
    with path.open("rb") as fh:
        tables = tomllib.load(fh).get("ground_station", {})
    for section, values in tables.items():
        if not isinstance(values, dict):
            raise ConfigError(f"{path}: [ground_station.{section}] must be a table of keys")
        keep = {k: v for k, v in values.items() if not cfg.user_set(f"{section}.{k}")}
        if keep:
            cfg = cfg.replace(section, **keep)
    return cfg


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


def _check_airframe(name_or_path: str) -> None:
    """ConfigError naming the shipped profiles for an --airframe the simulator has no file for
    (its own rule, sim_bridge.airframes.path: a bare name is config/airframes/NAME.toml), before
    anything starts."""
    bare = "/" not in name_or_path and not name_or_path.endswith(".toml")
    if not (AIRFRAME_DIR / f"{name_or_path}.toml" if bare else Path(name_or_path)).is_file():
        names = ", ".join(sorted(p.stem for p in AIRFRAME_DIR.glob("*.toml")))
        raise ConfigError(f"--airframe {name_or_path}: no such airframe (one of {names}, or a .toml file)")


def _check_px4(cfg: Config, opts: DemoOptions) -> None:
    """ConfigError for what a PX4 demo cannot do (SIH: pushes, a mocap stream; either: a fleet, signing)."""
    if opts.vehicles != 1:
        raise ConfigError("--vehicles with --px4: one PX4 at a time")
    if cfg.link.signing_key_file:
        raise ConfigError("signing with --px4: this PX4 build has no MAVLink 2 signing")
    if opts.airframe is not None:  # PX4 flies the built-in simulator's physics, mocap stream and all
        if opts.mocap != "sim":
            raise ConfigError(f"--mocap {opts.mocap} with --px4 --airframe: PX4 flies on the simulated mocap stream "
                              "(--mocap sim), which the ground station forwards to it as ODOMETRY")
        return
    if opts.scenario is not None:
        raise ConfigError("--scenario with --px4: PX4 SIH takes no external force, so there are no pushes")
    if opts.mocap != "vehicle":
        raise ConfigError(f"--mocap {opts.mocap} with --px4: PX4 SITL serves no mocap stream, fly on --mocap vehicle")
    if opts.sim_config:
        raise ConfigError("--sim-config with --px4: it configures the built-in simulated vehicle (with --airframe, "
                          "PX4 flies that one)")


def _sim_commands(cfg: Config, opts: DemoOptions, path: Path | None, out: Path) -> list[list[str]]:
    """The `sim-vehicle` command line(s) of this demo (a fleet may need several processes)."""
    truth = out / "truth.csv"
    px4 = [sys.executable, "-m", "sim_bridge.cli", "--px4", opts.px4, "--truth-log", str(truth),
           "--px4-workdir", str(out / "px4"), "--sysid", str(cfg.vehicle.sysid)] if opts.px4 is not None else []
    if px4 and opts.airframe is None:
        return [px4]
    if px4:  # PX4 flies the built-in simulator's airframe, scenario and mocap stream
        cmd = px4 + ["--airframe", opts.airframe, "--mocap", f"127.0.0.1:{opts.mocap_port}", "--scenario", str(path)]
        return [cmd + (["--config", opts.sim_config] if opts.sim_config else [])]
    cmd = [sys.executable, "-m", "sim_bridge.cli", "--mavlink", f"udpout:127.0.0.1:{opts.mavlink_port}",
           "--mocap", f"127.0.0.1:{opts.mocap_port}", "--scenario", str(path), "--truth-log", str(truth),
           "--sysid", str(cfg.vehicle.sysid)]
    if opts.sim_config:
        cmd += ["--config", opts.sim_config]
    if opts.airframe:
        cmd += ["--airframe", opts.airframe]
    if cfg.link.signing_key_file:  # the vehicle signs with the same key
        cmd += ["--signing-key", cfg.link.signing_key_file]
    if opts.vehicles > 1:
        cmd += ["--stagger", str(opts.stagger_s)]
    return sim_fleet_commands(cmd + _sim_pose_server(opts), opts.vehicles)


def weighed(ready_line: str) -> dict:
    """[vehicle] keys a user would measure on the simulated airframe (mass, inertia), from its
    ready line (`mass_kg=… inertia_kg_m2=a,b,c`); {} when it does not say."""
    keys = {}
    for word in ready_line.split():
        name, _, value = word.partition("=")
        if name == "mass_kg":
            keys["mass_kg"] = float(value)
        elif name == "inertia_kg_m2":
            keys["inertia_kg_m2"] = [float(v) for v in value.split(",")]
    return keys


def _mavlink_port(ready_line: str, default: int) -> int:
    """The port the vehicle sends to, from its ready line (`mavlink=udpout:HOST:PORT`)."""
    for word in ready_line.split():
        if word.startswith("mavlink=udpout:"):
            return int(word.rsplit(":", 1)[1].partition("(")[0])
    return default


async def _headless(cfg: Config, dopts: daemon.DaemonOptions, commands: list[list[str]],
                    px4: bool) -> tuple[int, Config]:
    """The simulators as this process's children, the daemon in this process; (exit code, the
    config flown: told the simulated vehicle's weighed mass)."""
    sims = []
    try:
        for sim_cmd in commands:
            sims.append(await asyncio.create_subprocess_exec(*sim_cmd, stdout=asyncio.subprocess.PIPE))
            ready = (await asyncio.wait_for(sims[-1].stdout.readline(), PX4_READY_TIMEOUT_S if px4
                                            else 20.0)).decode().strip()
            if not ready.startswith("sim-vehicle ready"):
                raise ConfigError(f"simulated vehicle did not start{': ' + ready if ready else ''}")
            print(ready, file=sys.stderr, flush=True)
            if len(sims) == 1:
                cfg = told_what_it_weighs(cfg.replace("link", url=f"udpin:127.0.0.1:{_mavlink_port(ready, 0)}")
                                          if px4 else cfg, ready)
        stop_handlers = {sig: signal.getsignal(sig) for sig in daemon.STOP_SIGNALS}
        try:
            return await daemon.run(cfg, dopts), cfg
        finally:  # the daemon ignores them once its flight is over; this process goes on (the report)
            for sig, handler in stop_handlers.items():
                signal.signal(sig, handler)
    finally:
        await asyncio.sleep(TRUTH_AFTER_LANDING_S)
        for sim in sims:
            if sim.returncode is None:
                sim.send_signal(signal.SIGINT)
        for sim in sims:
            try:
                await asyncio.wait_for(sim.wait(), SIM_STOP_TIMEOUT_S)
            except asyncio.TimeoutError:
                sim.kill()  # with --px4 its PX4 gets SIGTERM from the kernel (px4_sitl: PDEATHSIG)


def told_what_it_weighs(cfg: Config, ready_line: str) -> Config:
    """`cfg` told the simulated vehicle's mass and inertia from its ready line, as its user would
    weigh a real one, where the user has not set them."""
    measured = {k: v for k, v in weighed(ready_line).items() if not cfg.user_set(f"vehicle.{k}")}
    if not measured:
        return cfg
    cfg = cfg.replace("vehicle", **measured)
    airframe = next((w.partition("=")[2] for w in ready_line.split() if w.startswith("airframe=")), "simulated")
    cfg.origins.update({f"vehicle.{k}": f"the {airframe} airframe, weighed" for k in measured})
    print(f"the simulated vehicle weighs {cfg.vehicle.mass_kg:g} kg: told to the ground station as its user "
          "would (set [vehicle] mass_kg to fly it wrong)", file=sys.stderr, flush=True)
    return cfg


async def _in_tui(cfg: Config, dopts: daemon.DaemonOptions, opts: DemoOptions, path: Path, out: Path) -> int | None:
    """The TUI's own daemon (`tui.daemonproc`) starts the simulated vehicle and flies the demo as
    headless; the TUI attaches to it. The daemon's exit code, or None if the operator left it flying."""
    from groundstation.control_socket import default_path
    from groundstation.tui import app as tui
    from groundstation.tui import daemonproc, simproc

    extra = tuple(_sim_pose_server(opts)) + (("--airframe", opts.airframe) if opts.airframe else ())
    plan = simproc.plan(out, path, cfg.vehicle.sysid, f"udpin:127.0.0.1:{opts.mavlink_port}", opts.sim_config,
                        opts.mocap_port, opts.hand_port, cfg.link.signing_key_file or None, extra=extra)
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
    sih = opts.px4 is not None and opts.airframe is None  # PX4's own physics: no pushes
    if opts.airframe is not None:
        _check_airframe(opts.airframe)
    if opts.px4 is not None:
        _check_px4(cfg, opts)
    path = None
    if not sih:
        path = scenario_path(opts.scenario or "fig4")
        cfg = scenario_ground_station(cfg, path)
    fleet = opts.vehicles > 1
    if fleet and opts.mocap not in ("sim", "vehicle"):
        raise ConfigError(f"--vehicles {opts.vehicles} with --mocap {opts.mocap}: a fleet demo flies on the sim or vehicle stream")
    out = Path(cfg.log.dir) / time.strftime("demo-%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    truth = out / "truth.csv"
    if sih:
        duration = opts.duration_s or PX4_HOVER_S + TAKEOFF_ALLOWANCE_S
    else:
        duration = opts.duration_s or (scenario_end_s(path) + (opts.vehicles - 1) * opts.stagger_s
                                       + TAKEOFF_ALLOWANCE_S + SETTLE_AFTER_SCENARIO_S)
    gs_cfg = cfg.replace("link", url=f"udpin:127.0.0.1:{opts.mavlink_port}").with_fleet(opts.vehicles)
    cfg = gs_cfg.replace("mocap", **_demo_mocap(opts)).replace("log", dir=str(out))
    dopts = daemon.DaemonOptions(vehicle_url=None, link=opts.link,
                                 duration_s=duration, json_status=opts.json_status, log_stem="flight")
    in_tui = (opts.px4 is None and not fleet and not opts.headless and not opts.json_status
              and sys.stdout.isatty() and sys.stderr.isatty())
    if in_tui:  # the same ground station in its own process, the operator's screen attached to it
        code = await _in_tui(cfg, dopts, opts, path, out)
        if code is None:
            return DemoResult(0, out, {})
    else:
        code, cfg = await _headless(cfg, dopts, _sim_commands(cfg, opts, path, out), opts.px4 is not None)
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
