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
    run = _Lockstep(fun_vg, x0, bounds, max_iter, memory, gtol, ftol, max_backtracks)
    while run.step():
        pass
    return run.result()


class _Lockstep:
    """The state of B L-BFGS problems run in lock step: one trial point per running problem
    and round, accepted by an Armijo test or backtracked (:func:`minimise_batched`)."""

    def __init__(self, fun_vg: BatchedValueGrad, x0: np.ndarray, bounds: tuple[float, float], max_iter: int,
                 memory: int, gtol: float, ftol: float, max_backtracks: int) -> None:
        self.fun_vg, (self.lo, self.hi) = fun_vg, bounds
        self.max_iter, self.gtol, self.ftol, self.max_backtracks = max_iter, gtol, ftol, max_backtracks
        b, p = x0.shape
        self.x = np.clip(x0, self.lo, self.hi)
        self.S, self.Yh, self.rho = np.zeros((b, memory, p)), np.zeros((b, memory, p)), np.zeros((b, memory))
        self.its, self.nev = np.zeros(b, dtype=int), np.ones(b, dtype=int)
        self.status = np.array(["running"] * b, dtype=object)
        f, self.g = (np.asarray(a, dtype=float) for a in fun_vg(self.x, np.arange(b)))
        self.rounds = 1
        bad = ~np.isfinite(f) | ~np.all(np.isfinite(self.g), axis=1)
        self.status[bad] = "non_finite_start"
        self.f = np.where(bad, np.inf, f)
        self.status[~bad & (_projected_gradient(self.x, self.g, self.lo, self.hi) <= gtol)] = "gtol"
        self.d, self.t = np.zeros((b, p)), np.zeros(b)
        self.steepest = np.zeros(b, dtype=bool)  # current direction is -g (memory was empty)
        self.backtracks = np.zeros(b, dtype=int)
        first = np.flatnonzero(self.status == "running")
        if first.size:
            self.new_direction(first)

    def new_direction(self, idx: np.ndarray) -> None:
        """Direction and first trial step for problems idx (after an accepted step or a reset)."""
        lo, hi = self.lo, self.hi
        xi, gi = self.x[idx], self.g[idx]
        free = ~(((xi <= lo) & (gi > 0)) | ((xi >= hi) & (gi < 0)))
        q = np.where(free, gi, 0.0)
        di = -np.where(free, _two_loop(q, self.S[idx], self.Yh[idx], self.rho[idx]), 0.0)
        empty = self.rho[idx, -1] == 0
        uphill = np.einsum("kp,kp->k", di, gi) >= 0  # cannot happen with exact arithmetic
        self.rho[idx[uphill]], self.S[idx[uphill]], self.Yh[idx[uphill]] = 0.0, 0.0, 0.0
        di = np.where(uphill[:, None], -q, di)
        sd = empty | uphill
        norm = np.linalg.norm(di, axis=1)
        self.d[idx] = di
        self.t[idx] = np.where(sd, np.minimum(1.0, 1.0 / np.where(norm > 0, norm, 1.0)), 1.0)  # as L-BFGS-B
        self.steepest[idx] = sd
        self.backtracks[idx] = 0

    def step(self) -> bool:
        """One round: a trial point for every running problem; False once none runs."""
        act = np.flatnonzero(self.status == "running")
        if act.size == 0:
            return False
        xt = np.clip(self.x[act] + self.t[act, None] * self.d[act], self.lo, self.hi)
        ft, gt = (np.asarray(a, dtype=float) for a in self.fun_vg(xt, act))
        self.rounds += 1
        self.nev[act] += 1
        finite = np.isfinite(ft) & np.all(np.isfinite(gt), axis=1)
        step = xt - self.x[act]
        pred = np.einsum("kp,kp->k", self.g[act], step)  # predicted first-order change (< 0 normally)
        f_old = self.f[act]
        armijo = ft <= f_old + ARMIJO_C1 * np.minimum(pred, 0.0)
        # below the ftol resolution any non-increase is accepted (and then stops on ftol)
        flat = (ft <= f_old) & (-pred <= self.ftol * np.maximum(np.abs(f_old), 1.0))
        ok = finite & (armijo | flat)
        if ok.any():
            self._accept(act[ok], xt[ok], ft[ok], gt[ok], step[ok], f_old[ok])
        if not ok.all():
            self._backtrack(act[~ok], finite[~ok], pred[~ok], ft[~ok])
        return True

    def _accept(self, acc: np.ndarray, xt: np.ndarray, ft: np.ndarray, gt: np.ndarray, s: np.ndarray,
                f_old: np.ndarray) -> None:
        """Take the accepted trial points, update the memory, and decide who stops."""
        y = gt - self.g[acc]
        sy, yy = np.einsum("kp,kp->k", s, y), np.einsum("kp,kp->k", y, y)
        kk = sy > _CURVATURE_EPS * yy
        keep = acc[kk]
        self.S[keep] = np.concatenate([self.S[keep, 1:], s[kk, None]], axis=1)
        self.Yh[keep] = np.concatenate([self.Yh[keep, 1:], y[kk, None]], axis=1)
        self.rho[keep] = np.concatenate([self.rho[keep, 1:], 1.0 / sy[kk, None]], axis=1)
        self.x[acc], self.f[acc], self.g[acc] = xt, ft, gt
        self.its[acc] += 1
        scale = np.maximum(np.maximum(np.abs(f_old), np.abs(ft)), 1.0)
        small = f_old - ft <= self.ftol * scale
        pg = _projected_gradient(self.x[acc], self.g[acc], self.lo, self.hi) <= self.gtol
        self.status[acc[small]] = "ftol"
        self.status[acc[pg]] = "gtol"
        self.status[acc[(self.its[acc] >= self.max_iter) & ~small & ~pg]] = "max_iter"
        cont = acc[self.status[acc] == "running"]
        if cont.size:
            self.new_direction(cont)

    def _backtrack(self, rej: np.ndarray, fin: np.ndarray, pr: np.ndarray, fr: np.ndarray) -> None:
        """Shorten the step of the rejected trial points (or give up, or forget the memory)."""
        self.backtracks[rej] += 1
        over = self.backtracks[rej] > self.max_backtracks
        self.status[rej[over & self.steepest[rej]]] = "line_search"
        # a predicted decrease below the ftol resolution cannot make progress (f is at its
        # round-off floor): stop as converged instead of backtracking into the noise
        self.status[rej[fin & (-pr <= self.ftol * np.maximum(np.abs(self.f[rej]), 1.0))]] = "ftol"
        # minimiser of the quadratic through f(0), slope pred / t and f(t), kept in [0.1 t, 0.5 t];
        # a non-finite trial point shrinks the step tenfold
        tt = self.t[rej]
        curv = np.where(fin, fr - self.f[rej] - pr, 0.0)
        tq = -pr * tt / (2.0 * np.where(curv > 0, curv, 1.0))
        tq = np.where(curv > 0, np.clip(tq, 0.1 * tt, 0.5 * tt), 0.5 * tt)
        self.t[rej] = np.where(fin, tq, 0.1 * tt)
        reset = rej[over & ~self.steepest[rej]]  # the quasi-Newton direction failed: forget the memory
        if reset.size:
            self.rho[reset], self.S[reset], self.Yh[reset] = 0.0, 0.0, 0.0
            self.new_direction(reset)

    def result(self) -> BatchedResult:
        conv = np.isin(self.status, ("gtol", "ftol"))
        return BatchedResult(self.x, self.f, self.g, self.its, self.nev, conv, tuple(str(s) for s in self.status),
                             self.rounds)
