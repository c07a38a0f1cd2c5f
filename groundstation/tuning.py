"""Live tuning that cannot destabilise: every change of the admittance (M, D, K), the switching
rule (threshold, dwell) or the controller's time constants is judged before it is applied.

The judge is the near-hover analysis of Section III (groundstation.analysis.near_hover) on both
the horizontal and the vertical axis: each of its three blocks (controller, admittance, filter)
must be stable with a margin — every pole that is not the admittance's own integrator (K = 0: the
vehicle stays where it was left, by design) decays within MAX_TIME_CONSTANT_S, and every
oscillating pair has a damping ratio of at least MIN_DAMPING. A threshold or dwell is judged
against the force noise floor measured at calibration, if there is one. The verdict names the
axis, the block and the eigenvalue.
"""

from __future__ import annotations

import numpy as np

from groundstation.analysis import spectrum as sp
from groundstation.analysis.near_hover import analyse
from groundstation.config import Config

MAX_TIME_CONSTANT_S = 20.0  # a pole slower than this is as good as on the axis for an operator
MIN_DAMPING = 0.1
LIVE_SECTIONS = {
    "admittance": ("mass_kg", "damping_ns_per_m", "stiffness_n_per_m"),
    "switching": ("threshold_n", "dwell_s"),
    "controller": ("position_time_constant_s", "position_damping_ratio", "attitude_time_constant_s",
                   "yaw_time_constant_s"),
}


def verdict(cfg: Config, noise_floor=None) -> str | None:
    """None when `cfg` may fly, else why not (axis, block, eigenvalue; or the noise floor)."""
    for axis in ("x", "z"):
        r = analyse(cfg, axis)
        for block in r.blocks:
            problem = _block_problem(block)
            if problem:
                return f"axis {axis}, {block.name} block: {problem}"
    if noise_floor is not None:
        floor = noise_floor.for_dwell(cfg.switching.dwell_s)
        problem = floor.verdict(cfg.switching.threshold_n)
        if problem:
            return problem
    return None


def _block_problem(block: sp.Spectrum) -> str | None:
    eigs = block.eigenvalues
    if block.stability in (sp.UNSTABLE, sp.MARGINAL_UNDAMPED):
        worst = eigs[np.argmax(eigs.real)]
        return f"{block.stability}, eigenvalue {_fmt(worst)} 1/s"
    scale = float(np.max(np.abs(eigs)))
    decaying = eigs[np.abs(eigs) > sp.AXIS_TOLERANCE_REL * scale]  # the integrator's zero is by design
    slow = decaying[decaying.real > -1.0 / MAX_TIME_CONSTANT_S]
    if slow.size:
        return (f"marginal: eigenvalue {_fmt(slow[0])} 1/s decays in {-1.0 / slow[0].real:.0f} s "
                f"(more than {MAX_TIME_CONSTANT_S:g} s)")
    for lam in decaying[decaying.imag > 0]:
        zeta = -lam.real / abs(lam)
        if zeta < MIN_DAMPING:
            return f"marginal: eigenvalue {_fmt(lam)} 1/s has damping ratio {zeta:.2f} (less than {MIN_DAMPING})"
    return None


def _fmt(z: complex) -> str:
    return f"{z.real:+.3g}{z.imag:+.3g}j" if abs(z.imag) > 0 else f"{z.real:+.3g}"


def live_change(cfg: Config, section: str, values: dict, noise_floor=None) -> tuple[Config | None, str]:
    """(the new config, "") when the change is valid and stable, else (None, why not). Validation
    is the config's own (a bad key, type or range is one line naming it)."""
    allowed = LIVE_SECTIONS.get(section)
    if allowed is None or any(k not in allowed for k in values):
        return None, f"[{section}] {', '.join(values)}: not a live setting (live: " + \
            "; ".join(f"[{s}] {', '.join(keys)}" for s, keys in LIVE_SECTIONS.items()) + ")"
    from groundstation.config import ConfigError

    try:
        new = cfg.replace(section, **values)
    except ConfigError as exc:
        return None, str(exc)
    problem = verdict(new, noise_floor)
    if problem:
        return None, f"refused: {problem}"
    return new, ""
