"""`groundstation` command line: argument parsing only."""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
from pathlib import Path

from groundstation import config
from groundstation.link.factory import LINK_KINDS
from groundstation.mocap.factory import DEMO_MOCAP_KINDS


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help="TOML file overriding config/default.toml")
    p.add_argument("--set", metavar="SECTION.KEY=VALUE", action="append", default=[],
                   help="override one config key (repeatable), e.g. --set admittance.mass_kg=[0.3,0.3,0.3]")


SIGNING_KEY_HELP = "MAVLink 2 signing key file (from `groundstation keygen`; default [link] signing_key_file)"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="groundstation", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    d = sub.add_parser("daemon", help="headless offboard daemon for a PX4 vehicle (SITL or real)")
    _common(d)
    d.add_argument("--vehicle", metavar="URL", help="MAVLink URL (default from [link] url: udpin:0.0.0.0:14540)")
    d.add_argument("--link", choices=LINK_KINDS, default="mavlink", help="vehicle link implementation")
    d.add_argument("--mocap", metavar="KIND[:ADDR]", help="pose source, e.g. sim:0.0.0.0:15010")
    d.add_argument("--no-takeoff", action="store_true", help="connect and stream, but do not take off")
    d.add_argument("--duration", type=float, metavar="S", help="land after S seconds")
    d.add_argument("--json", action="store_true", help="print one JSON status object per line, 1 Hz")
    d.add_argument("--signing-key", metavar="FILE", help=SIGNING_KEY_HELP)
    d.add_argument("--control", metavar="SOCKET",
                   help="the control socket the TUI attaches to (default: beside the flight log, <stem>.sock)")
    d.add_argument("--vehicles", type=int, metavar="N",
                   help="fly N vehicles numbered k = 1..N: sysid k, mocap body quad<k>, [link] url port + k - 1 "
                        "(or list them in the config's [[vehicles]])")
    d.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="N",
                   help="share a fleet's vehicles out over N ground-station processes, each with its own vehicles' "
                        "links (default: one per core); 1 = all in this process")

    m = sub.add_parser("demo", help="fly the built-in simulated vehicle on a scenario")
    _common(m)
    m.add_argument("--scenario", metavar="NAME|FILE", help="push scenario (default fig4)")
    m.add_argument("--headless", action="store_true", help="plain output (no terminal UI)")
    m.add_argument("--report", metavar="FILE", help="write the flight report as JSON")
    m.add_argument("--sim-config", metavar="FILE", help="the simulated vehicle's own config (its true parameters)")
    m.add_argument("--mavlink-port", type=int, default=14540, metavar="PORT")
    m.add_argument("--mocap-port", type=int, default=15010, metavar="PORT")
    m.add_argument("--duration", type=float, metavar="S", help="land after S seconds (default: scenario length)")
    m.add_argument("--json", action="store_true", help="print one JSON status object per line, 1 Hz")
    m.add_argument("--link", choices=LINK_KINDS, default="mavlink", help="vehicle link implementation")
    m.add_argument("--mocap", choices=DEMO_MOCAP_KINDS,
                   help="which pose stream of the simulated vehicle to fly on (default sim; vehicle with --px4 alone)")
    m.add_argument("--signing-key", metavar="FILE", help=SIGNING_KEY_HELP + "; the simulated vehicle gets it too")
    m.add_argument("--vehicles", type=int, default=1, metavar="N",
                   help="fly a simulated fleet of N side by side (sysid k, body quad<k>, ports + k - 1)")
    m.add_argument("--stagger", type=float, default=2.0, metavar="S",
                   help="with --vehicles: vehicle k feels the scenario's pushes (k - 1) * S seconds later")
    m.add_argument("--px4", nargs="?", const="", metavar="DIR",
                   help="fly PX4 SITL from this build folder instead (without DIR: $PX4_BUILD_DIR): SIH's own quadrotor "
                        "(a hover on --mocap vehicle), or with --airframe real PX4 firmware flying that simulated "
                        "airframe and the scenario (docs/px4.md)")
    m.add_argument("--airframe", metavar="NAME|FILE",
                   help="the simulated vehicle's airframe profile (sim-vehicle --list-airframes; with --px4: PX4 flies it, "
                        "e.g. iris for airframe 10016; default quad); the ground station is told its mass and inertia, as a user "
                        "who weighed it")

    u = sub.add_parser("tui", help="the operator's terminal UI, a client of the daemon it starts (or attaches to)")
    _common(u)
    u.add_argument("--sim", action="store_true", help="start the simulated vehicle (as the demo does) and fly it")
    u.add_argument("--scenario", metavar="NAME|FILE", help="with --sim: the pushes the simulated vehicle feels")
    u.add_argument("--vehicle", metavar="URL", help="MAVLink URL (default from [link] url; with --sim: free ports)")
    u.add_argument("--link", choices=LINK_KINDS, default="mavlink", help="vehicle link implementation")
    u.add_argument("--mocap", metavar="KIND[:ADDR]", help="pose source (with --sim: the simulated vehicle's)")
    u.add_argument("--hand-force", type=float, default=1.5, metavar="N",
                   help="with --sim: the push of the arrow / PgUp / PgDn keys, N (default 1.5)")
    u.add_argument("--vehicles", type=int, metavar="N",
                   help="fly N vehicles numbered k = 1..N (sysid k, mocap body quad<k>, [link] url port + k - 1), "
                        "shown as a table; with --sim: one sim-vehicle --count N")
    u.add_argument("--attach", nargs="?", const="", metavar="SOCKET",
                   help="attach to a running ground station's control socket (default: the newest live one "
                        "under [log] dir) instead of starting one")
    u.add_argument("--view", action="store_true", help="watch only: never take the controls")

    k = sub.add_parser("keygen", help="create a MAVLink 2 signing key file (32 random bytes, mode 0600)")
    k.add_argument("file", metavar="FILE", help="the key file to create (never overwritten)")

    r = sub.add_parser("reproduce", help="fly a paper experiment on the simulated vehicle and draw its figure")
    _common(r)
    r.add_argument("experiment", choices=["fig4"], help="fig4: the interaction experiment of Section IV")
    r.add_argument("--out", default="fig4.png", metavar="PNG", help="figure file (a .md table is written beside it)")

    p = sub.add_parser("plot", help="draw the Fig. 4 style figure of a saved flight log")
    p.add_argument("log", metavar="LOG", help="flight log CSV (flight.csv)")
    p.add_argument("--truth", metavar="CSV", help="the simulator's truth log, to draw the true force too")
    p.add_argument("--overlay", metavar="CSV", help="another flight log drawn over it (a replay's: replay --out)")
    p.add_argument("--out", metavar="PNG", help="figure file (default: LOG with .png)")
    p.add_argument("--config", metavar="FILE", help=argparse.SUPPRESS)
    p.add_argument("--set", action="append", default=[], help=argparse.SUPPRESS)

    rp = sub.add_parser("replay", help="re-run the estimator, switching and admittance on a recorded flight "
                                       "(--set: with other parameters), side by side with what was recorded")
    _common(rp)
    rp.add_argument("log", metavar="LOG", help="STEM.inputs, STEM.csv (the .inputs beside it), a demo directory, or a .tlog")
    rp.add_argument("--truth", metavar="CSV", help="the simulator's truth log (default: truth.csv beside LOG)")
    rp.add_argument("--json", action="store_true", help="print one JSON object: the recorded and the replayed figures")
    rp.add_argument("--out", metavar="CSV", help="write the replayed flight log here (and its .events.txt), for plot --overlay")

    b = sub.add_parser("bench", help="benchmarks: estimator step, tick latency in the daemon, vehicles per process")
    from bench import run as bench_run

    bench_run.add_arguments(b)

    a = sub.add_parser("analyze", help="near-hover analysis (paper Section III): eigenvalues and separation")
    _common(a)
    from groundstation.analysis import cli as analysis_cli

    analysis_cli.add_arguments(a)
    return parser


FLYING_COMMANDS = ("daemon", "tui", "demo", "reproduce")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "keygen":
            from groundstation.link.signing import write_new_key

            write_new_key(args.file)
            print(f"wrote a new 32-byte signing key to {args.file} (mode 0600); give the same file to the vehicle",
                  file=sys.stderr)
            return 0
        if args.command == "bench":
            from bench import run as bench_run

            return bench_run.run_cli(args)
        cfg = config.load(args.config, args.set)
        if getattr(args, "signing_key", None):
            cfg = cfg.replace("link", signing_key_file=args.signing_key)
        if args.command in FLYING_COMMANDS:
            from groundstation import tuning

            problem = tuning.verdict(cfg)
            if problem:  # the near-hover analysis first: a set that would not fly stably never flies
                raise config.ConfigError(f"refused by the near-hover analysis: {problem}")
        if args.command == "daemon":
            from groundstation import daemon

            if args.vehicles is not None:
                cfg = cfg.with_fleet(args.vehicles)
            if args.workers < 1:
                raise config.ConfigError(f"--workers {args.workers}: expected 1 or more")
            opts = daemon.DaemonOptions(vehicle_url=args.vehicle, link=args.link, mocap=args.mocap, takeoff=not args.no_takeoff,
                                        duration_s=args.duration, json_status=args.json, control_path=args.control,
                                        workers=args.workers)
            return asyncio.run(daemon.run(cfg, opts))
        if args.command == "reproduce":
            from groundstation import reproduce

            return asyncio.run(reproduce.fig4(cfg, args.out))
        if args.command == "plot":
            from groundstation import plots

            truth = args.truth
            if truth is None and (Path(args.log).parent / "truth.csv").exists():
                truth = Path(args.log).parent / "truth.csv"
            out = plots.figure(args.log, args.out or Path(args.log).with_suffix(".png"), truth,
                               cfg.switching.threshold_n, overlay_csv=args.overlay)
            print(out)
            return 0
        if args.command == "replay":
            from groundstation.replay import cli as replay_cli

            return replay_cli.run(args)
        if args.command == "analyze":
            from groundstation.analysis import cli as analysis_cli

            return analysis_cli.run(args, cfg)
        if args.command == "tui":
            from groundstation.tui import app as tui

            opts = tui.TuiOptions(vehicle_url=args.vehicle, link=args.link, mocap=args.mocap,
                                  hand_force_n=args.hand_force, vehicles=args.vehicles, attach=args.attach,
                                  view=args.view)
            return tui.main(cfg, opts, sim=args.sim, scenario=args.scenario)
        if args.command == "demo":
            from groundstation import demo

            opts = demo.DemoOptions(scenario=args.scenario, report_path=args.report, sim_config=args.sim_config,
                                    mavlink_port=args.mavlink_port, mocap_port=args.mocap_port,
                                    duration_s=args.duration, json_status=args.json, link=args.link,
                                    mocap=args.mocap or ("vehicle" if args.px4 is not None and args.airframe is None
                                                         else "sim"),
                                    headless=args.headless, vehicles=args.vehicles, stagger_s=args.stagger,
                                    px4=args.px4, airframe=args.airframe)
            return asyncio.run(demo.run(cfg, opts)).code
    except config.ConfigError as exc:
        print(f"groundstation: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a port in use, an unwritable log directory, ...
        print(f"groundstation: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return 2


if __name__ == "__main__":
    sys.exit(main())
