"""Command line of the near-hover analysis: print (and optionally save) it for the loaded config.

The main CLI adds a subcommand with `add_arguments`, loads the config (--config / --set applied)
and calls `run(args, cfg)`. Exit status: 1 when A_CL is unstable, or when the separation check
fails (then the analysis itself is wrong and its numbers are not to be trusted); 2 when the JSON
file cannot be written.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from groundstation.analysis import spectrum as sp
from groundstation.analysis.near_hover import NearHoverResult, analyse
from groundstation.analysis.plant import AXES
from groundstation.config import Config

BLOCK_LABELS = {"controller": "controller (A+BK1)", "admittance": "admittance (A_ad)",
                "filter": "filter (A_K−LC_K)", "closed loop": "closed loop (A_CL)"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--axis", choices=AXES, default="x",
                        help="x: lateral/pitch model of the paper; z: vertical thrust model (default x)")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON to FILE")


def run(args: argparse.Namespace, cfg: Config) -> int:
    result = analyse(cfg, args.axis)
    print(report(result))
    if args.json:
        try:
            with open(args.json, "w", encoding="utf-8") as fh:
                json.dump(to_json(result), fh, indent=2, ensure_ascii=False)
                fh.write("\n")
        except OSError as exc:
            print(f"groundstation: error: cannot write {args.json}: {exc.strerror}", file=sys.stderr)
            return 2
    return 0 if result.separation_holds and not result.closed_loop.unstable else 1


def verdict(r: NearHoverResult) -> str:
    if r.closed_loop.unstable:
        bad = [b.name for b in r.blocks if b.unstable]
        return (f"UNSTABLE: A_CL has max Re λ = {r.closed_loop.max_real_per_s:+.3g} 1/s"
                f" (unstable block: {', '.join(bad) or 'none'})")
    if not r.separation_holds:
        return (f"separation FAILS: mismatch {r.mismatch_rel:.1e} relative, construction check "
                f"{r.construction_mismatch_rel:.1e} relative")
    return f"separation holds: mismatch {r.mismatch_rel:.1e} relative"


def report(r: NearHoverResult) -> str:
    flags = (f"feedforward {'on' if r.feedforward else 'off'}, "
             f"force compensation {'on' if r.force_compensation else 'off'}")
    lines = [f"near-hover analysis, axis {r.axis}: s = ({', '.join(r.plant.state_names)}); {flags}",
             "",
             f"{'block':<20} {'stability':<22} {'slowest τ [s]':>13}  damping ratios"]
    for b in (*r.blocks, r.closed_loop):
        tau = "—" if b.slowest_time_constant_s is None else f"{b.slowest_time_constant_s:.4g}"
        zetas = ", ".join(f"{z:.3f}" for z in b.damping_ratios) or "—"
        lines.append(f"{BLOCK_LABELS[b.name]:<20} {b.stability:<22} {tau:>13}  {zetas}")
    lines += ["", f"{'block':<20} {'block eigenvalue [1/s]':>24} {'A_CL eigenvalue [1/s]':>24} {'|Δ| [1/s]':>10}"]
    union = np.concatenate([b.eigenvalues for b in r.blocks])
    owner = [b.name for b in r.blocks for _ in b.eigenvalues]
    rows, cols = sp.matched(union, r.closed_loop.eigenvalues)
    for i, j in sorted(zip(rows, cols), key=lambda ij: (owner[ij[0]], union[ij[0]].real)):
        lam, mu = union[i], r.closed_loop.eigenvalues[j]
        lines.append(f"{owner[i]:<20} {_complex(lam):>24} {_complex(mu):>24} {abs(lam - mu):>10.1e}")
    lines += ["",
              f"largest mismatch: {r.mismatch_abs_per_s:.1e} 1/s absolute, {r.mismatch_rel:.1e} relative to max|λ|",
              f"construction check (blocks vs. substitution in (s, ξ_r, ŝ, f̂)): "
              f"{r.construction_mismatch_rel:.1e} relative",
              verdict(r)]
    return "\n".join(lines)


def to_json(r: NearHoverResult) -> dict:
    def block(b: sp.Spectrum) -> dict:
        return {"eigenvalues": [[float(lam.real), float(lam.imag)] for lam in b.eigenvalues],
                "stability": b.stability, "slowest_time_constant_s": b.slowest_time_constant_s,
                "damping_ratios": list(b.damping_ratios)}

    return {"axis": r.axis, "states": list(r.plant.state_names), "feedforward": r.feedforward,
            "force_compensation": r.force_compensation,
            "blocks": {b.name: block(b) for b in r.blocks}, "closed_loop": block(r.closed_loop),
            "mismatch_abs_per_s": r.mismatch_abs_per_s, "mismatch_rel": r.mismatch_rel,
            "construction_mismatch_rel": r.construction_mismatch_rel,
            "separation_holds": r.separation_holds, "unstable": r.closed_loop.unstable,
            "verdict": verdict(r)}


def _complex(z: complex) -> str:
    return f"{z.real:+.6g} {'+' if z.imag >= 0 else '-'} {abs(z.imag):.6g}j"
