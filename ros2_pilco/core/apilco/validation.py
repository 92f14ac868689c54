"""GP model validation (thesis section 7-2): VAF per state and the residual test.

NumPy/SciPy only (used by the monitor node and offline reports). A model that fits leaves
residuals eps = y - yhat (Eq. 7-3) that look like the measurement noise N(0, sigma^2). The
thesis shows the VAF (Eq. 7-8) stays high even when this fails, because the states vary far
more than the noise, so the residual test (histogram vs the noise pdf, plus a
Kolmogorov-Smirnov test here) is the one that detects a model error.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from scipy import stats

from ros2_pilco.core.apilco.tracker import positive_per_state


def _pair(y: Any, yhat: Any) -> tuple[np.ndarray, np.ndarray]:
    """Validate measurements y and predictions yhat: both [T, D] (or [T]), finite, T >= 2."""
    y_a, yh_a = np.asarray(y, dtype=float), np.asarray(yhat, dtype=float)
    if y_a.ndim == 1:
        y_a = y_a[:, None]
    if yh_a.ndim == 1:
        yh_a = yh_a[:, None]
    if y_a.ndim != 2 or y_a.shape != yh_a.shape:
        raise ValueError(f"y and yhat must both be [T, D]; got {np.shape(y)} and {np.shape(yhat)}")
    if y_a.shape[0] < 2:
        raise ValueError(f"need at least 2 samples, got {y_a.shape[0]}")
    for name, a in (("y", y_a), ("yhat", yh_a)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} contains NaN or inf")
    return y_a, yh_a


def _sigma(sigma: Any, dim: int) -> np.ndarray:
    return positive_per_state(sigma, dim, "sigma")


def vaf(y: Any, yhat: Any) -> np.ndarray:
    """Variance Accounted For per state in %, Eq. (7-8): (1 - var[y - yhat] / var[y]) * 100.

    y, yhat: [T, D] (or [T]); returns [D]. 100 for a perfect model, 0 for a predictor that
    explains none of the variation (e.g. a constant); negative when it adds variance.
    """
    y_a, yh_a = _pair(y, yhat)
    var_y = np.var(y_a, axis=0)
    if np.any(var_y == 0):
        raise ValueError(f"var[y] is zero for state(s) {np.flatnonzero(var_y == 0).tolist()}")
    return (1.0 - np.var(y_a - yh_a, axis=0) / var_y) * 100.0


@dataclasses.dataclass(frozen=True)
class ResidualTest:
    """Residual test of one state: histogram vs N(0, sigma^2) and a KS goodness of fit."""

    bin_edges: np.ndarray  # [B + 1]
    density: np.ndarray  # [B] empirical density (integrates to 1)
    model_density: np.ndarray  # [B] N(0, sigma^2) pdf at the bin centres
    sigma: float
    mean: float
    std: float  # ddof=1
    ks_statistic: float
    p_value: float  # KS test against N(0, sigma^2): small -> residuals are not the noise


def residual_test(residuals: Any, sigma: Any, bins: int | str = 30) -> list[ResidualTest]:
    """Per-state residual test of eps [T, D] (or [T]) against the assumed noise N(0, sigma^2).

    sigma: scalar or [D]. bins: passed to numpy.histogram (count or rule such as "auto").
    The mean is NOT removed: the noise is assumed zero-mean, so an offset is a misfit too.
    """
    r = np.asarray(residuals, dtype=float)
    if r.ndim == 1:
        r = r[:, None]
    if r.ndim != 2 or r.shape[0] < 2:
        raise ValueError(f"residuals must be [T >= 2, D], got shape {np.shape(residuals)}")
    if not np.all(np.isfinite(r)):
        raise ValueError("residuals contain NaN or inf")
    if isinstance(bins, int) and not isinstance(bins, bool) and bins < 1:
        raise ValueError(f"bins must be >= 1, got {bins}")
    s = _sigma(sigma, r.shape[1])
    out = []
    for d in range(r.shape[1]):
        dens, edges = np.histogram(r[:, d], bins=bins, density=True)
        centres = 0.5 * (edges[:-1] + edges[1:])
        ks = stats.kstest(r[:, d], "norm", args=(0.0, s[d]))
        out.append(ResidualTest(
            bin_edges=edges,
            density=dens,
            model_density=stats.norm.pdf(centres, loc=0.0, scale=s[d]),
            sigma=float(s[d]),
            mean=float(np.mean(r[:, d])),
            std=float(np.std(r[:, d], ddof=1)),
            ks_statistic=float(ks.statistic),
            p_value=float(ks.pvalue),
        ))
    return out


def residual_report(y: Any, yhat: Any, sigma: Any, bins: int | str = 30,
                    alpha: float = 0.01) -> dict[str, Any]:
    """VAF and residual test of a one-step model on held-out data, as plain Python types.

    y: [T, D] measurements, yhat: [T, D] one-step predictions (Eqs. 7-1, 7-2), sigma: the
    assumed noise std (scalar or [D]). ``consistent[d]`` is True when the KS test does not
    reject N(0, sigma_d^2) at level ``alpha``.
    """
    if not (np.isfinite(alpha) and 0.0 < alpha < 1.0):
        raise ValueError(f"alpha must lie in (0, 1), got {alpha!r}")
    y_a, yh_a = _pair(y, yhat)
    tests = residual_test(y_a - yh_a, sigma, bins=bins)  # Eq. (7-3)
    return {
        "n_samples": int(y_a.shape[0]),
        "vaf_percent": vaf(y_a, yh_a).tolist(),
        "sigma": [t.sigma for t in tests],
        "residual_mean": [t.mean for t in tests],
        "residual_std": [t.std for t in tests],
        "ks_statistic": [t.ks_statistic for t in tests],
        "ks_p_value": [t.p_value for t in tests],
        "alpha": float(alpha),
        "consistent": [bool(t.p_value >= alpha) for t in tests],
        "histograms": [
            {"bin_edges": t.bin_edges.tolist(), "density": t.density.tolist(),
             "model_density": t.model_density.tolist()}
            for t in tests
        ],
    }
