"""What a replay prints: the switching rule's figures of the recorded flight beside the replayed one.

Each side: switches (into and out of interaction), false switches and per-push detection delays
(both need the simulator's truth log: report.switching_figures, each side with its own threshold),
and the |f̂| noise floor the loop measured in its hover calibration (control/noise_floor.py: the
highest |f̂| held for a dwell). The replayed side also says how far its f̂ and its reference came
from the recorded ones (largest norm of the difference over the ticks).
"""

from __future__ import annotations

import numpy as np

from groundstation.replay.engine import Run
from groundstation.report import switching_figures

IDENTICAL = 1e-9  # |Δf̂| (N) and |Δreference| (m) below which a replay reproduces the flight


MATCH_S = 0.003  # a replayed tick and a recorded row this close in time are the same tick (a .tlog's)


def side(run: Run | None, truth: dict | None) -> dict:
    if run is None:
        return dict.fromkeys(("switches", "false_switches", "detect_delay_s", "noise_floor_n"))
    s = switching_figures(run.t_s, run.mode, truth, run.threshold_n, run.dwell_s)
    return {"switches": s["switches"], "false_switches": s["false_switches"], "detect_delay_s": s["detect_delay_s"],
            "noise_floor_n": None if run.noise_floor_n is None else round(run.noise_floor_n, 4)}


def _matched(a: Run, b: Run) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the same ticks in a and b: all of them when the runs have the same ticks, else
    matched by time (a .tlog's replay against its flight CSV)."""
    if np.array_equal(a.t_s, b.t_s):
        every = np.arange(len(a.t_s))
        return every, every
    nearest = np.clip(np.searchsorted(b.t_s, a.t_s), 1, len(b.t_s) - 1)
    nearest -= np.abs(b.t_s[nearest - 1] - a.t_s) < np.abs(b.t_s[nearest] - a.t_s)
    close = np.flatnonzero(np.abs(b.t_s[nearest] - a.t_s) <= MATCH_S)
    return close, nearest[close]


def largest_difference(a: Run, b: Run | None, attr: str) -> float | None:
    """max over the ticks of |a − b| of an (n, 3) attribute; None when there is nothing to compare."""
    if b is None or not len(a.t_s) or not len(b.t_s):
        return None
    ia, ib = _matched(a, b)
    if not len(ia):
        return None
    return float(np.nanmax(np.linalg.norm(getattr(a, attr)[ia] - getattr(b, attr)[ib], axis=1)))


def airborne_agreement(a: Run, b: Run) -> str:
    """|f̂ a − f̂ b| over the ticks both spent in the same hovering mode: what a .tlog replay
    reproduces away from the mode changes it times a tick or so apart."""
    ia, ib = _matched(a, b)
    same = (a.mode[ia] == b.mode[ib]) & np.isin(a.mode[ia], ("position", "interaction"))
    if not same.any():
        return "no ticks in position or interaction mode in both"
    d = np.linalg.norm(a.force_ned_n[ia[same]] - b.force_ned_n[ib[same]], axis=1)
    return (f"in position/interaction mode in both ({same.sum()} ticks): max |Δf̂| {d.max():.3g} N, "
            f"RMS {np.sqrt(np.mean(d * d)):.3g} N; modes differ on {int((a.mode[ia] != b.mode[ib]).sum())} ticks")


def compare(recorded: Run | None, replayed: Run, truth: dict | None) -> dict:
    """The `--json` object: `recorded` and `replayed`, and replayed.max_force_difference_n."""
    out = {"recorded": side(recorded, truth), "replayed": side(replayed, truth)}
    out["replayed"]["max_force_difference_n"] = largest_difference(replayed, recorded, "force_ned_n")
    return out


def identity_line(recorded: Run, base: Run) -> str:
    """How exactly the replay with the recorded parameters reproduced the flight."""
    df = largest_difference(base, recorded, "force_ned_n")
    dr = largest_difference(base, recorded, "reference_ned_m")
    if df is None or dr is None:
        return "with the recorded parameters: nothing to compare (no ticks, or not the same ticks)"
    same = df <= IDENTICAL and dr <= IDENTICAL and bool(np.all(base.mode == recorded.mode))
    verdict = "identical (≤ 1e-9)" if same else "NOT identical (has the loop's code changed since the flight?)"
    return f"with the recorded parameters: max |Δf̂| {df:.3g} N, max |Δreference| {dr:.3g} m, modes " \
           f"{'the same' if np.all(base.mode == recorded.mode) else 'differ'}: {verdict}"


def table(result: dict, recorded: Run | None, replayed: Run, truth: dict | None) -> str:
    """The side-by-side text."""
    rec, rep = result["recorded"], result["replayed"]
    takeoff = np.flatnonzero(replayed.mode == "takeoff")
    t0 = replayed.t_s[takeoff[0]] if takeoff.size else replayed.t_s[0] if len(replayed.t_s) else 0.0

    def fmt(v, pattern="{}", unit=""):
        return "n/a" if v is None else pattern.format(v) + unit

    def delays(v):
        return "n/a" if v is None else ", ".join("missed" if d is None else f"{d:.2f}" for d in v) or "no pushes"

    def spans(run: Run | None):
        if run is None:
            return "n/a"
        inter = switching_figures(run.t_s, run.mode, None, run.threshold_n, run.dwell_s)["interaction_intervals"]
        return ", ".join(f"{a - t0:.1f}–{b - t0:.1f}" for a, b in inter) or "none"

    def switching(run: Run | None):
        return "n/a" if run is None else f"{run.threshold_n:g} / {run.dwell_s:g}"

    rows = [
        ("threshold (N) / dwell (s)", switching(recorded), switching(replayed)),
        ("switches", fmt(rec["switches"]), fmt(rep["switches"])),
        ("false switches", fmt(rec["false_switches"]), fmt(rep["false_switches"])),
        ("detection delay per push (s)", delays(rec["detect_delay_s"]), delays(rep["detect_delay_s"])),
        ("|f̂| noise floor (N)", fmt(rec["noise_floor_n"], "{:.4f}"), fmt(rep["noise_floor_n"], "{:.4f}")),
        ("interaction (s after take-off)", spans(recorded), spans(replayed)),
    ]
    width = max(len(r[0]) for r in rows) + 2
    col = max(len("recorded"), *(len(r[1]) for r in rows)) + 2
    lines = [f"{'':<{width}}{'recorded':<{col}}replayed"] + [f"{a:<{width}}{b:<{col}}{c}" for a, b, c in rows]
    dr = largest_difference(replayed, recorded, "reference_ned_m")
    lines.append(f"max |f̂ replayed − recorded|: {fmt(rep['max_force_difference_n'], '{:.3g}', ' N')}; "
                 f"max |reference replayed − recorded|: {fmt(dr, '{:.3g}', ' m')} (the reference these parameters make)")
    if truth is None:
        lines.append("(false switches and detection delays need the simulator's truth log: --truth CSV)")
    return "\n".join(lines)
