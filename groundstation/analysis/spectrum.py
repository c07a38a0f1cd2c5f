"""Eigenvalue bookkeeping: stability of a block, its slowest time constant and damping, and the
optimal matching of two spectra (the separation check of Section III-E)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STABLE = "stable"
MARGINAL_INTEGRATOR = "marginal (integrator)"
MARGINAL_UNDAMPED = "marginal (undamped)"
UNSTABLE = "unstable"
# eigenvalues within this fraction of the spectral radius of the imaginary axis are on it: the
# zero of the admittance integrator comes out of A_CL as round-off of order 1e-15·max|λ|
AXIS_TOLERANCE_REL = 1e-9


@dataclass(frozen=True)
class Spectrum:
    name: str
    eigenvalues: np.ndarray  # complex, sorted by real part then imaginary part
    stability: str
    slowest_time_constant_s: float | None  # −1/Re of the slowest nonzero pole; None if Re ≥ 0
    damping_ratios: tuple[float, ...]  # −Re/|λ| of each complex pair, ascending

    @property
    def unstable(self) -> bool:
        return self.stability == UNSTABLE

    @property
    def max_real_per_s(self) -> float:
        return float(np.max(self.eigenvalues.real))


def spectrum(name: str, matrix: np.ndarray, scale_per_s: float | None = None) -> Spectrum:
    """Eigenvalues of `matrix` and their classification; `scale_per_s` sets what counts as zero
    (default: this matrix's own spectral radius)."""
    eigs = np.linalg.eigvals(matrix)
    eigs = eigs[np.lexsort((eigs.imag, eigs.real))]
    tol = AXIS_TOLERANCE_REL * (float(np.max(np.abs(eigs))) if scale_per_s is None else scale_per_s)
    nonzero = eigs[np.abs(eigs) > tol]
    slowest = float(np.max(nonzero.real)) if nonzero.size else 0.0
    pairs = eigs[eigs.imag > tol]
    return Spectrum(name, eigs, _stability(eigs, tol),
                    -1.0 / slowest if slowest < -tol else None,
                    tuple(sorted(float(-lam.real / abs(lam)) for lam in pairs)))


def _stability(eigs: np.ndarray, tol: float) -> str:
    if np.any(eigs.real > tol):
        return UNSTABLE
    on_axis = eigs[eigs.real >= -tol]
    if on_axis.size == 0:
        return STABLE
    # a repeated eigenvalue on the axis is a Jordan chain in these companion-like blocks (e.g.
    # D = K = 0 makes x_r a double integrator of f̂): it grows without bound
    gaps = np.abs(on_axis[:, None] - on_axis[None, :])
    np.fill_diagonal(gaps, np.inf)
    if np.any(gaps <= tol):
        return UNSTABLE
    return MARGINAL_INTEGRATOR if np.all(np.abs(on_axis) <= tol) else MARGINAL_UNDAMPED


def matched(union: np.ndarray, eigs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(row, col) indices pairing union[row] with eigs[col] so that the sum of |λ − μ| is least."""
    # here, not at the top: scipy.optimize takes ~0.45 s to import, and of everything that imports
    # this module (every ground-station process, through tuning) only the analysis CLI pairs spectra
    from scipy.optimize import linear_sum_assignment

    return linear_sum_assignment(np.abs(union[:, None] - eigs[None, :]))


def mismatch(union: np.ndarray, eigs: np.ndarray) -> tuple[float, float]:
    """(largest |λ − μ| over the optimal pairing, the same relative to max |μ|)."""
    rows, cols = matched(union, eigs)
    worst = float(np.max(np.abs(union[rows] - eigs[cols])))
    return worst, worst / max(float(np.max(np.abs(eigs))), np.finfo(float).tiny)
