"""Consistency: is an estimate's error as large as its own covariance says?

The NEES of the position against the estimate's covariance (plus the reference's, where
it has one) with its chi-square bound and the band of its mean (Bar-Shalom), and the
fraction of stamps whose error per axis lies inside +/- 3 sigma, for the plots.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.stats import chi2

from graphloc.diagnostics import CHI2_95
from graphloc.evaluation.association import Matched, position_errors


def _nees(e: np.ndarray, s: np.ndarray) -> np.ndarray:
    """e_k^T S_k^-1 e_k per row; NaN where S_k is not finite and positive definite."""
    out = np.full(len(e), np.nan)
    ok = np.all(np.isfinite(s), axis=(1, 2))
    ok[ok] = np.all(np.linalg.eigvalsh(s[ok]) > 0, axis=1)
    out[ok] = np.einsum("ni,ni->n", e[ok], np.linalg.solve(s[ok], e[ok][:, :, None])[:, :, 0])
    return out


def mean_band(dof: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """The two-sided ``level`` band of the mean of ``n`` independent chi-square(``dof``)
    samples: [chi2.ppf(a, n dof), chi2.ppf(1 - a, n dof)] / n with a = (1 - level) / 2.

    Bar-Shalom's test of a filter's consistency. Errors are correlated from one stamp to
    the next, so their mean spreads wider than this: a strict test for long runs (the band
    narrows as 1 / sqrt(n)); the fraction inside the one-sample bound is the robust one.
    """
    a = (1.0 - level) / 2.0
    lo, hi = chi2.ppf([a, 1.0 - a], n * dof) / n
    return float(lo), float(hi)


def nees_position(matched: Matched, dims: tuple[int, ...] = (0, 1, 2)) -> dict[str, Any] | None:
    """Normalized estimation error squared of the position over ``dims`` (0, 1, 2 = x y z).

    NEES_k = e_k^T S_k^-1 e_k with S = the estimate's covariance, plus the reference's when it
    has one (withheld GNSS fixes are noisy and independent of the estimate), cut to ``dims``
    (the block, not the block of the inverse: the other axes are marginalized, not held).
    Its mean is len(dims) for a consistent estimator, inside ``band_95`` (``mean_band``),
    and it stays inside the chi-square 95% bound 95% of the time (``in_95``). Samples whose
    S is not positive definite are skipped (counted). None when the estimate has no
    covariance.
    """
    if matched.est_cov is None:
        return None
    d = list(dims)
    s = matched.est_cov[:, d][:, :, d]
    if matched.ref_cov is not None:
        s = s + matched.ref_cov[:, d][:, :, d]
    nees = _nees(position_errors(matched)[:, d], s)
    ok = np.isfinite(nees)
    skipped = int((~ok).sum())
    if not np.any(ok):
        return {"count": 0, "skipped": skipped}
    bound = CHI2_95[len(d)]
    mean, count = float(np.mean(nees[ok])), int(ok.sum())
    band = mean_band(len(d), count)
    return {
        "mean": mean,
        "median": float(np.median(nees[ok])),
        "in_95": float(np.mean(nees[ok] <= bound)),
        "bound_95": bound,
        "band_95": list(band),
        "mean_in_band": band[0] <= mean <= band[1],
        "dof": len(d),
        "count": count,
        "skipped": skipped,
    }

@dataclass
class ErrorSeries:
    """Per-stamp errors for plots: t (M,), error (M, 3), estimate covariance (M, 3, 3)."""

    t: np.ndarray
    error: np.ndarray
    covariance: np.ndarray | None


def inside_sigma(series: ErrorSeries, n_sigma: float = 3.0) -> np.ndarray | None:
    """(3,) fraction of stamps whose error on x, y, z lies within +/- n_sigma of that axis's
    own sigma (0.9973 per axis at 3 sigma for a consistent Gaussian estimate); None without
    covariances. Stamps with a non-finite variance are left out."""
    if series.covariance is None:
        return None
    var = np.diagonal(series.covariance, axis1=1, axis2=2)
    ok = np.isfinite(var) & (var >= 0)
    inside = np.abs(series.error) <= n_sigma * np.sqrt(np.where(ok, var, 0.0))
    counts = ok.sum(axis=0)
    return np.where(counts > 0, (inside & ok).sum(axis=0) / np.maximum(counts, 1), np.nan)
