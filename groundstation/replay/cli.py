"""`groundstation replay LOG [--set key=value …] [--config FILE] [--truth CSV] [--json] [--out CSV]`
(arguments in groundstation/cli.py).

LOG is a flight's STEM.inputs, its STEM.csv (the .inputs beside it is used), a demo's directory, or a
.tlog (tlog.py: what it can and cannot reproduce). The recorded parameters are replayed first and
checked against what the flight's loop answered; then, with --set/--config, the new parameters
(applied over the recorded config, validated as everywhere). --out writes the replayed flight as a
flight log (CSV and events), which `groundstation plot LOG --overlay CSV` draws over the recorded one.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from groundstation import config, flightlog
from groundstation.replay import engine, figures, inputlog, tlog
from groundstation.report import read_truth
from groundstation.types import VehicleStatus


def resolve(log: str) -> Path:
    """The file to replay: an input log where there is one, else the .tlog (a directory: its first
    flight, flight-v1 of a fleet's)."""
    path = Path(log)
    if path.is_dir():
        found = sorted(path.glob("*.inputs")) or sorted(path.glob("*.tlog"))
        if not found:
            raise config.ConfigError(f"{path}: no flight's .inputs or .tlog in this directory")
        return found[0]
    if not path.exists():
        raise config.ConfigError(f"{path}: no such file")
    if path.suffix in (".inputs", ".tlog"):
        return path
    for suffix in (".inputs", ".tlog"):
        if path.with_suffix(suffix).exists():
            return path.with_suffix(suffix)
    raise config.ConfigError(f"{path}: neither {path.with_suffix('.inputs').name} nor "
                             f"{path.with_suffix('.tlog').name} beside it")


def truth_beside(path: Path) -> Path | None:
    """truth.csv beside the log (a fleet demo's flight-v<k>: truth_<k>.csv)."""
    fleet = re.search(r"-v(\d+)$", path.stem)
    candidate = path.parent / (f"truth_{fleet.group(1)}.csv" if fleet else "truth.csv")
    return candidate if candidate.exists() else None


def run(args: argparse.Namespace) -> int:
    from groundstation.fleet import single_threaded_blas

    single_threaded_blas()  # as the flight computed it (and no BLAS threads spinning for small matrices)
    try:
        return _run(args)
    except (inputlog.InputLogError, engine.ReplayError, tlog.TlogError, config.ConfigError) as exc:
        print(f"groundstation: error: {exc}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    path = resolve(args.log)
    say = (lambda text: print(text, file=sys.stderr)) if args.json else print
    if path.suffix == ".tlog":
        recorded, replayed = _from_tlog(path, args, say)
    else:
        recorded, replayed = _from_inputs(path, args, say)
    for note in replayed.notes:
        say(f"note: {note}")
    truth_path = Path(args.truth) if args.truth else truth_beside(path)
    truth = read_truth(truth_path) if truth_path else None
    result = figures.compare(recorded, replayed, truth)
    if args.out:
        _write(Path(args.out), replayed)
        say(f"replayed flight log: {args.out}")
    if args.json:
        print(json.dumps(result))
    else:
        print(figures.table(result, recorded, replayed, truth))
    return 0


def _from_inputs(path: Path, args: argparse.Namespace, say) -> tuple[engine.Run, engine.Run]:
    """The recorded parameters first (checked against the record), then the new ones, if any."""
    inputs = inputlog.read(path)
    if inputs.truncated:
        say(f"note: {inputs.truncated}")
    pinned = config.override_keys(args.config, args.set)
    new_cfg = config.overridden(inputs.config, args.config, args.set)
    recorded = engine.recorded(inputs)
    base = engine.replay(inputs, inputs.config, keep_rows=bool(args.out) and not pinned)
    recorded.noise_floor_n = base.noise_floor_n  # what the flight's loop measured, as its replay shows
    ticks = len(recorded.t_s)
    say(f"replay of {path}: {ticks} ticks over {recorded.t_s[-1] - recorded.t_s[0] if ticks else 0:.1f} s, "
        f"{len(inputs.records) - ticks - 1} other inputs")
    say(figures.identity_line(recorded, base))
    if not pinned:
        return recorded, base
    say("replayed with " + ", ".join(f"{k} = {_value(new_cfg, k)}" for k in sorted(pinned)))
    return recorded, engine.replay(inputs, new_cfg, pinned, keep_rows=bool(args.out))


def _from_tlog(path: Path, args: argparse.Namespace, say) -> tuple[engine.Run | None, engine.Run]:
    """A .tlog holds no config: --config is the flight's (the recorded side is judged with its
    switching), --set the changes over it."""
    new_cfg = config.load(args.config, args.set)
    inputs, recorded, found = tlog.read(path, new_cfg, config.load(args.config).switching)
    say(f"replay of {path} (a .tlog: not bit-exact, docs/replay.md): {found}")
    replayed = engine.replay(inputs, new_cfg, keep_rows=bool(args.out))
    if recorded is None:
        say("recorded side: none (no flight CSV beside the .tlog, and the .tlog holds no estimate)")
    else:
        say(f"recorded side: {path.with_suffix('.csv').name}; " + figures.airborne_agreement(replayed, recorded))
    return recorded, replayed


def _value(cfg: config.Config, key: str):
    section, _, name = key.partition(".")
    return getattr(getattr(cfg, section), name)


def _write(out: Path, run: engine.Run) -> None:
    log = flightlog.FlightLog(out.parent, out.stem)
    vehicle = VehicleStatus(flight_mode="replay")
    for values, armed in run.rows:
        vehicle.armed = armed
        log.record_values(values, vehicle)
    for t, text in run.events:
        log.event(t, text)
    log.close()
