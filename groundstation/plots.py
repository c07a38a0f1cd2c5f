"""The figure of the paper's Fig. 4 from a flight log (and, when there is one, the simulator's truth).

Panels: x (north) and height, each with the reference (dashed), the actual position (solid) and the
estimated external force (dotted, right axis; the true force in a thin line when known); then |f̂|
against the switching threshold, with interaction mode shaded. Heights and vertical forces are drawn
upwards positive (−z of NED), as in the paper. An overlay (another flight log on the same clock: a
replay's, `groundstation replay --out`) adds its reference, its |f̂| and its interaction mode (hatched).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from groundstation import flightlog
from groundstation.report import intervals, read_truth


def figure(flight_csv: str | Path, out_png: str | Path, truth_csv: str | Path | None = None,
           threshold_n: float | None = None, title: str | None = None,
           overlay_csv: str | Path | None = None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log = flightlog.read(flight_csv)
    t_all = np.array(log["t_s"])
    mode = np.array(log["mode"])
    flying = np.flatnonzero(~np.isin(mode, ("idle", "landed")))
    t0 = t_all[flying[0]] if flying.size else t_all[0]
    t = t_all - t0
    truth = read_truth(truth_csv) if truth_csv else None
    tt = truth["t_mono_s"] - t0 if truth else None
    threshold = threshold_n if threshold_n is not None else 0.3
    inter = intervals(t, mode == "interaction")
    # on take-off and landing f̂ also holds the floor's reaction: draw it only while hovering
    hovering = np.isin(mode, ("calibrating", "position", "interaction"))

    def shown(values, hovering=hovering) -> np.ndarray:
        return np.where(hovering, np.asarray(values, float), np.nan)

    over = flightlog.read(overlay_csv) if overlay_csv else None
    over_inter = []
    if over is not None:
        ot, omode = np.array(over["t_s"]) - t0, np.array(over["mode"])
        over_inter = intervals(ot, omode == "interaction")
        over_hovering = np.isin(omode, ("calibrating", "position", "interaction"))
        over_name = Path(overlay_csv).stem

    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True, constrained_layout=True)
    panels = [("x", "x (north) [m]", 1.0), ("z", "height [m]", -1.0)]
    for ax, (name, label, sign) in zip(axes[:2], panels):
        ax.plot(t, sign * np.array(log[f"{name}r_m"]), "--", color="tab:green", label="reference")
        ax.plot(t, sign * np.array(log[f"{name}_m"]), "-", color="tab:blue", label="position (estimate)")
        if over is not None:
            ax.plot(ot, sign * np.array(over[f"{name}r_m"]), "-.", color="tab:purple", label=f"reference ({over_name})")
        ax.set_ylabel(label)
        fax = ax.twinx()
        fax.plot(t, sign * shown(log[f"f{name}_n"]), ":", color="tab:red", label="estimated force")
        if truth is not None:
            fax.plot(tt, sign * truth[f"f{name}_n"], "-", color="black", lw=0.8, label="true force (simulator)")
        fax.set_ylabel(f"force {'up' if sign < 0 else 'north'} [N]", color="tab:red")
        for a, b in inter:
            ax.axvspan(a, b, color="0.85", zorder=0)
        for a, b in over_inter:
            ax.axvspan(a, b, fill=False, hatch="//", edgecolor="tab:purple", lw=0, zorder=0)
        lines = ax.get_lines() + fax.get_lines()
        ax.legend(lines, [line.get_label() for line in lines], loc="upper left", fontsize=8, ncol=2)
    ax = axes[2]
    ax.plot(t, shown(log["f_norm_n"]), color="tab:red", label="|f̂|")
    if truth is not None:
        f_true = np.linalg.norm(np.column_stack([truth[c] for c in ("fx_n", "fy_n", "fz_n")]), axis=1)
        ax.plot(tt, f_true, color="black", lw=0.8, label="|f| true (simulator)")
    ax.axhline(threshold, ls="--", color="0.5", label=f"threshold {threshold:g} N")
    for a, b in inter:
        ax.axvspan(a, b, color="0.85", zorder=0)
    if over is not None:
        ax.plot(ot, shown(over["f_norm_n"], over_hovering), color="tab:purple", lw=0.8, label=f"|f̂| ({over_name})")
    for a, b in over_inter:
        ax.axvspan(a, b, fill=False, hatch="//", edgecolor="tab:purple", lw=0, zorder=0)
    ax.set_ylabel("|force| [N]")
    ax.set_xlabel("time since take-off [s]")
    ax.legend(loc="upper left", fontsize=8, ncol=3)
    axes[0].set_title(title or "Admittance control: reference, position and estimated force "
                      "(grey: interaction mode)")
    out = Path(out_png)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
