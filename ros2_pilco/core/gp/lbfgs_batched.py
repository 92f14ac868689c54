"""Lock-stepped L-BFGS: B independent box-bounded minimisations, one batched evaluation per round.

Why: the E output GPs are E independent training problems.  Summing them into
one L-BFGS problem couples their line searches and needs many more iterations;
separate optimisers do not, but evaluate one output at a time.  Here every
problem keeps its own L-BFGS history, search direction and line search, and the
problems advance in lock step: each *round* is ONE call of the objective on all
problems that are still running, each at its own trial point.

Per problem (Nocedal & Wright, Algorithms 7.4/7.5, with box bounds by
projection): the direction is the two-loop product ``-H g`` of the free
components (a component sitting on a bound with its gradient pushing outwards
is held fixed); the step is found by backtracking on the projected path until
the Armijo condition holds, with safeguarded quadratic interpolation.  A curvature
pair is stored only if ``s^T y > 0`` so ``H`` stays positive definite.  A
non-finite value or gradient (e.g. a failed Cholesky) rejects the trial point.
A problem stops (is frozen) on the projected-gradient tolerance ``gtol`` or the
relative decrease ``ftol`` (both as in SciPy's L-BFGS-B; ``ftol`` also when a
rejected trial step predicts less than that decrease, i.e. f is at its
round-off floor), its iteration limit, or a line search that fails even along
the steepest descent.

NumPy only (no JAX), so the objective may be anything that maps ``[k, P]``
points to ``[k]`` values and ``[k, P]`` gradients.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

#: ``fun_vg(x [k, P], idx [k]) -> (values [k], gradients [k, P])`` for problems ``idx``.
BatchedValueGrad = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]

ARMIJO_C1 = 1e-4
_CURVATURE_EPS = 1e-10  # keep a pair only if s^T y > eps * y^T y


@dataclass(frozen=True)
class BatchedResult:
    """Outcome per problem: x [B, P], fun [B], grad [B, P], iterations / evaluations [B],
    converged [B] (gtol or ftol reached), status [B] (``gtol``, ``ftol``, ``max_iter``,
    ``line_search``, ``non_finite_start``) and the number of batched calls ``rounds``."""

    x: np.ndarray
    fun: np.ndarray
    grad: np.ndarray
    iterations: np.ndarray
    evaluations: np.ndarray
    converged: np.ndarray
    status: tuple[str, ...]
    rounds: int


def _projected_gradient(x: np.ndarray, g: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """max |P(x - g) - x| per row (SciPy's L-BFGS-B stopping measure)."""
    return np.max(np.abs(np.clip(x - g, lo, hi) - x), axis=1)


def _two_loop(q: np.ndarray, S: np.ndarray, Yh: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """H q for every row by the L-BFGS two-loop recursion (N&W Algorithm 7.4).

    q: [k, P]; S, Yh: [k, m, P] curvature pairs, newest last; rho: [k, m] = 1/(s^T y),
    0 for empty slots (which then have no effect).  H0 = (s^T y / y^T y) I of the newest pair.
    """
    m = S.shape[1]
    alpha = np.zeros(rho.shape)
    for i in range(m - 1, -1, -1):
        alpha[:, i] = rho[:, i] * np.einsum("kp,kp->k", S[:, i], q)
        q = q - alpha[:, i, None] * Yh[:, i]
    yy = np.einsum("kp,kp->k", Yh[:, -1], Yh[:, -1])
    gamma = np.where(rho[:, -1] > 0, 1.0 / np.where(rho[:, -1] > 0, rho[:, -1] * yy, 1.0), 1.0)
    r = gamma[:, None] * q
    for i in range(m):
        beta = rho[:, i] * np.einsum("kp,kp->k", Yh[:, i], r)
        r = r + (alpha[:, i] - beta)[:, None] * S[:, i]
    return r


def minimise_batched(
    fun_vg: BatchedValueGrad,
    x0: np.ndarray,
    *,
    bounds: tuple[float, float] = (-np.inf, np.inf),
    max_iter: int = 300,
    memory: int = 10,
    gtol: float = 1e-7,
    ftol: float = 1e-12,
    max_backtracks: int = 20,
) -> BatchedResult:
    """Minimise B independent functions in lock step; x0: [B, P], same box ``bounds`` for all.

    ``fun_vg(x [k, P], idx [k])`` evaluates problems ``idx`` (a subset of 0..B-1, only the
    running ones) at the rows of ``x``.  Non-finite outputs reject that trial point.
    """
    x0 = np.asarray(x0, dtype=float)
    if x0.ndim != 2 or not np.all(np.isfinite(x0)):
        raise ValueError(f"x0 must be a finite [B, P] array, got shape {x0.shape}")
    if max_iter < 1 or memory < 1:
        raise ValueError(f"need max_iter >= 1 and memory >= 1, got {max_iter}, {memory}")
    lo, hi = bounds
    b, p = x0.shape
    x = np.clip(x0, lo, hi)
    S, Yh, rho = np.zeros((b, memory, p)), np.zeros((b, memory, p)), np.zeros((b, memory))
    its, nev = np.zeros(b, dtype=int), np.ones(b, dtype=int)
    status = np.array(["running"] * b, dtype=object)
    f, g = (np.asarray(a, dtype=float) for a in fun_vg(x, np.arange(b)))
    rounds = 1
    bad = ~np.isfinite(f) | ~np.all(np.isfinite(g), axis=1)
    status[bad] = "non_finite_start"
    f = np.where(bad, np.inf, f)
    status[~bad & (_projected_gradient(x, g, lo, hi) <= gtol)] = "gtol"
    d, t = np.zeros((b, p)), np.zeros(b)
    steepest = np.zeros(b, dtype=bool)  # current direction is -g (memory was empty)
    backtracks = np.zeros(b, dtype=int)

    def new_direction(idx: np.ndarray) -> None:
        """Direction and first trial step for problems idx (after an accepted step or a reset)."""
        xi, gi = x[idx], g[idx]
        free = ~(((xi <= lo) & (gi > 0)) | ((xi >= hi) & (gi < 0)))
        q = np.where(free, gi, 0.0)
        di = -np.where(free, _two_loop(q, S[idx], Yh[idx], rho[idx]), 0.0)
        empty = rho[idx, -1] == 0
        uphill = np.einsum("kp,kp->k", di, gi) >= 0  # cannot happen with exact arithmetic
        rho[idx[uphill]], S[idx[uphill]], Yh[idx[uphill]] = 0.0, 0.0, 0.0
        di = np.where(uphill[:, None], -q, di)
        sd = empty | uphill
        norm = np.linalg.norm(di, axis=1)
        d[idx] = di
        t[idx] = np.where(sd, np.minimum(1.0, 1.0 / np.where(norm > 0, norm, 1.0)), 1.0)  # as L-BFGS-B
        steepest[idx] = sd
        backtracks[idx] = 0

    first = np.flatnonzero(status == "running")
    if first.size:
        new_direction(first)
    while True:
        act = np.flatnonzero(status == "running")
        if act.size == 0:
            break
        xt = np.clip(x[act] + t[act, None] * d[act], lo, hi)
        ft, gt = (np.asarray(a, dtype=float) for a in fun_vg(xt, act))
        rounds += 1
        nev[act] += 1
        finite = np.isfinite(ft) & np.all(np.isfinite(gt), axis=1)
        step = xt - x[act]
        pred = np.einsum("kp,kp->k", g[act], step)  # predicted first-order change (< 0 normally)
        f_old = f[act]
        armijo = ft <= f_old + ARMIJO_C1 * np.minimum(pred, 0.0)
        # below the ftol resolution any non-increase is accepted (and then stops on ftol)
        flat = (ft <= f_old) & (-pred <= ftol * np.maximum(np.abs(f_old), 1.0))
        ok = finite & (armijo | flat)

        if ok.any():
            acc, s, y = act[ok], step[ok], gt[ok] - g[act[ok]]
            sy, yy = np.einsum("kp,kp->k", s, y), np.einsum("kp,kp->k", y, y)
            kk = sy > _CURVATURE_EPS * yy
            keep = acc[kk]
            S[keep] = np.concatenate([S[keep, 1:], s[kk, None]], axis=1)
            Yh[keep] = np.concatenate([Yh[keep, 1:], y[kk, None]], axis=1)
            rho[keep] = np.concatenate([rho[keep, 1:], 1.0 / sy[kk, None]], axis=1)
            x[acc], f[acc], g[acc] = xt[ok], ft[ok], gt[ok]
            its[acc] += 1
            scale = np.maximum(np.maximum(np.abs(f_old[ok]), np.abs(ft[ok])), 1.0)
            small = f_old[ok] - ft[ok] <= ftol * scale
            pg = _projected_gradient(x[acc], g[acc], lo, hi) <= gtol
            status[acc[small]] = "ftol"
            status[acc[pg]] = "gtol"
            status[acc[(its[acc] >= max_iter) & ~small & ~pg]] = "max_iter"
            cont = acc[status[acc] == "running"]
            if cont.size:
                new_direction(cont)

        if not ok.all():
            rej, fin, pr, fr = act[~ok], finite[~ok], pred[~ok], ft[~ok]
            backtracks[rej] += 1
            over = backtracks[rej] > max_backtracks
            status[rej[over & steepest[rej]]] = "line_search"
            # a predicted decrease below the ftol resolution cannot make progress (f is at its
            # round-off floor): stop as converged instead of backtracking into the noise
            status[rej[fin & (-pr <= ftol * np.maximum(np.abs(f[rej]), 1.0))]] = "ftol"
            # minimiser of the quadratic through f(0), slope pred / t and f(t), kept in [0.1 t, 0.5 t];
            # a non-finite trial point shrinks the step tenfold
            tt = t[rej]
            curv = np.where(fin, fr - f[rej] - pr, 0.0)
            tq = -pr * tt / (2.0 * np.where(curv > 0, curv, 1.0))
            tq = np.where(curv > 0, np.clip(tq, 0.1 * tt, 0.5 * tt), 0.5 * tt)
            t[rej] = np.where(fin, tq, 0.1 * tt)
            reset = rej[over & ~steepest[rej]]  # the quasi-Newton direction failed: forget the memory
            if reset.size:
                rho[reset], S[reset], Yh[reset] = 0.0, 0.0, 0.0
                new_direction(reset)

    conv = np.isin(status, ("gtol", "ftol"))
    return BatchedResult(x, f, g, its, nev, conv, tuple(str(s) for s in status), rounds)
