"""The PILCO toolbox's optimiser: ``minimize.m`` with the options of its cart-pole set-up.

The toolbox (UCL-SML/pilco-matlab, ``util/minimize.m`` by C. E. Rasmussen, called by
``base/learnPolicy.m`` with ``opt.length = 150`` and ``opt.MFEPLS = 30`` in
``scenarios/cartPole/settings_cp.m``) sets no ``opt.method``, so for fewer than 1000
parameters it runs **BFGS** with a dense inverse-Hessian estimate, not conjugate gradients.
Each iteration is one line search along ``-H df`` that looks for a point with a lower
value and a directional slope of at most ``SIG`` = 0.5 times the initial one in magnitude
(strong Wolfe-Powell conditions with no sufficient-decrease margin), by cubic extrapolation
(steps grow by at most 5x) and then cubic interpolation, within ``MFEPLS`` evaluations.
A point where the objective is not finite is bisected towards the last good point and
evaluated again. The first trial step of a line search is the last accepted step, clipped
to [1e-7, 1] in parameter-space length. Nothing is bounded.

A failed line search (no point met the conditions within its evaluations) keeps the best
point it saw and the search goes on from there; a second failure in a row ends it.
``length`` counts line searches, as the toolbox's ``opt.length`` does.

:func:`minimize` returns the last point, its value, and the number of line searches; the
objective's exceptions (a wall-time budget, a stop request, the caller's flat rule raised in
``callback``) propagate to the caller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

Objective = Callable[[np.ndarray], tuple[float, np.ndarray]]

SIG = 0.5  # BFGS: |slope| at the accepted point <= SIG * |slope at the start|
RHO = 0.0  # sufficient decrease margin: the accepted value only has to be below the start's
INT = 0.1  # interpolated points stay this fraction of the bracket away from its ends
EXT = 5.0  # an extrapolated step is at most this many times the last one
MFEPLS = 30  # evaluations per line search (settings_cp.m; minimize.m's own default is 10)


@dataclass
class _Point:
    x: float  # step along the search direction
    f: float
    df: np.ndarray | None
    s: float  # directional derivative df . d


def _min_cubic(x: float, df: float, s0: float, s1: float, extrapolate: bool) -> float:
    """Minimiser of the cubic through (0, 0, slope s0) and (x, df, slope s1), kept in the
    safeguards of ``minCubic``: extrapolation to [(1 + INT) x, EXT x], interpolation to
    [INT x, (1 - INT) x]; a minimiser that is not real or not finite falls back to EXT x or x/2."""
    a = -6.0 * df + 3.0 * (s0 + s1) * x
    b = 3.0 * df - (2.0 * s0 + s1) * x
    disc = b * b - a * s0 * x
    with np.errstate(all="ignore"):
        z = -s0 * x * x / (b + math.sqrt(disc)) if disc >= 0 and b + math.sqrt(disc) != 0 else math.nan
    if extrapolate:
        if not math.isfinite(z) or z < x or z > x * EXT:
            z = EXT * x
        return max(z, (1.0 + INT) * x)
    if not math.isfinite(z) or z < 0 or z > x:
        z = x / 2.0
    return min(max(z, INT * x), (1.0 - INT) * x)


class _WolfePowell:
    """``wp``: -2 the value is not below the start's, 0 the slope is still steeply negative,
    1 the slope is steeply positive, 2 both conditions hold (a NaN compares false, as in MATLAB)."""

    def __init__(self, p0: _Point) -> None:
        self.a, self.b, self.c = RHO * p0.s, p0.f, -SIG * p0.s

    def __call__(self, p: _Point) -> int:
        if p.f > self.a * p.x + self.b:
            return -1 if self.a > 0 else -2
        if p.s < -self.c:
            return 0
        if p.s > self.c:
            return 1
        return 2


def _finite(p: _Point) -> bool:
    return math.isfinite(p.f) and math.isfinite(p.s)


def _line_search(fun: Objective, x0: np.ndarray, f0: float, df0: np.ndarray, d: np.ndarray, s: float,
                 step: float, limit: int) -> tuple[np.ndarray, float, float, np.ndarray, bool]:
    """``lineSearch``: (x, step, f, df, ok) at the point found along ``d`` from ``x0``."""
    p0 = _Point(0.0, f0, df0, s)
    p1 = p0
    wp = _WolfePowell(p0)
    p3 = _Point(step, math.nan, None, math.nan)
    j = 0

    def evaluate(p: _Point, back: _Point) -> _Point:
        """Evaluate at p.x; a non-finite result is bisected towards ``back`` and tried again."""
        nonlocal j
        while j < limit:
            j += 1
            f, g = fun(x0 + p.x * d)
            f = float(f)
            g = np.asarray(g, dtype=float)
            sl = float(g @ d)
            if math.isfinite(f) and math.isfinite(sl):
                return _Point(p.x, f, g, sl)
            p = _Point((back.x + p.x) / 2.0, math.nan, None, math.nan)
        return p

    while True:  # extrapolate while the slope is still steeply negative
        p3 = evaluate(p3, p1)
        if wp(p3) != 0 or j >= limit:
            break
        p0, p1 = p1, p3
        p3 = _Point(p0.x + _min_cubic(p1.x - p0.x, p1.f - p0.f, p0.s, p1.s, True), math.nan, None, math.nan)
    while True:  # interpolate inside the bracket [p1, p3]
        if not _finite(p3):
            p2 = p1
            break
        p2 = p3 if p1.f > p3.f else p1
        if wp(p2) > 1 or j >= limit:
            break
        trial = _Point(p1.x + _min_cubic(p3.x - p1.x, p3.f - p1.f, p1.s, p3.s, False), math.nan, None, math.nan)
        p2 = evaluate(trial, p1)
        if not _finite(p2):  # the evaluations ran out on non-finite values
            p2 = p1
        if (wp(p2) > -1 and p2.s > 0) or wp(p2) < -1:
            p3 = p2
        else:
            p1 = p2
    return x0 + p2.x * d, p2.x, p2.f, p2.df, wp(p2) >= 2  # p2 is finite: p1 always is


def minimize(fun: Objective, x0: np.ndarray, length: int, *, evals_per_search: int = MFEPLS,
             callback: Callable[[np.ndarray], None] | None = None) -> tuple[np.ndarray, float, int]:
    """BFGS of ``minimize.m`` for ``length`` line searches from ``x0``; ``fun(x) -> (f, df)``.

    Returns (x, f, line searches run). ``callback(x)`` runs after every line search. The
    start must be finite (the toolbox stops with an error otherwise): ``ValueError``.
    """
    x0 = np.asarray(x0, dtype=float).copy()
    f0, df0 = fun(x0)
    f0, df0 = float(f0), np.asarray(df0, dtype=float)
    if not (math.isfinite(f0) and np.all(np.isfinite(df0))):
        raise ValueError("the objective is not finite at the initial parameters")
    n = x0.size
    H = np.eye(n)
    r = -df0
    s = float(-(r @ r))
    b = -1.0 / (s - 1.0)
    i, ok = 0, True
    x, f = x0, f0
    while i < length:
        norm = float(np.linalg.norm(r))
        if norm == 0.0:  # a stationary point: nothing left to search along
            break
        b = max(min(b, 1.0 / norm), 1e-7 / norm)
        x, b, f1, df1, success = _line_search(fun, x0, f0, df0, r, s, b, evals_per_search)
        i += 1
        if not success:
            if not ok:
                f = f1
                break
            ok = False
        else:
            ok = True
            t, y = x - x0, df1 - df0
            ty = float(t @ y)
            if ty != 0.0 and math.isfinite(ty):  # (minimize.m would divide by zero here)
                Hy = H @ y
                H = H + (ty + float(y @ Hy)) / ty**2 * np.outer(t, t) - np.outer(Hy, t) / ty - np.outer(t, Hy) / ty
        r = -H @ df1
        s = float(r @ df1)
        x0, f0, df0, f = x, f1, df1, f1
        if callback is not None:
            callback(x)
    return x, f, i
