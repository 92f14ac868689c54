"""Gradient-based policy search (Section 3-3-3, Eqs. (3-67), (3-74)-(3-78)).

The expected return of the moment-matching rollout is differentiated by JAX
(reverse mode through ``lax.scan``, which is exactly the chain rule of
Eqs. (3-74)-(3-78)) and minimised with scipy's L-BFGS-B (``optimizer="lbfgsb"``,
log length-scales bounded; ``"lbfgsb_unbounded"``, nothing bounded), or with the PILCO
toolbox's own optimiser (``optimizer="minimize"``: BFGS with Wolfe-Powell line searches,
unbounded; :mod:`ros2_pilco.core.policy.minimize`). L-BFGS-B never sees a non-finite value:
it is reported as a large cost with a zero gradient; ``minimize`` sees it as the
toolbox's does and bisects back. Either way the best finite iterate is kept, and a
search that never saw a finite value fails loudly so the caller keeps its previous
policy.
"""

from __future__ import annotations

import functools
import logging
import time
from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np
from scipy.optimize import Bounds, minimize

from ros2_pilco.core.config.scenario import POLICY_OPTIMIZERS as OPTIMIZERS
from ros2_pilco.core.gp.model import GPPosterior
from ros2_pilco.core.policy import controllers
from ros2_pilco.core.policy.minimize import minimize as toolbox_minimize
from ros2_pilco.core.prediction.rollout import RolloutSpec, expected_return

log = logging.getLogger(__name__)


class PolicySearchError(RuntimeError):
    """The policy search produced no finite objective value."""


class _BudgetSpent(Exception):
    """Raised inside the objective when the search's wall-time budget is used up."""


class _Flat(Exception):
    """Raised after an iteration when the search stopped improving (``flat_iters``)."""


@dataclass(frozen=True)
class PolicySearchResult:
    policy: controllers.ControllerParams
    predicted_cost: float  # expected return J of the returned policy
    initial_cost: float
    iterations: int
    evaluations: int
    seconds: float
    message: str


def value_and_grad_fn(like: controllers.ControllerParams, spec: RolloutSpec) -> Callable:
    """A jitted ``(vec, like, model, m0, s0[, obs_var]) -> (J, dJ/dvec)`` for policies of ``like``'s type.

    ``like`` supplies the fixed entries (σ_ε,π of a GP controller) as an argument, not a
    compiled-in constant, and the function is cached per (controller type, spec): a new
    learning iteration with the same array shapes (n >= M with the sparse model, a resumed
    session, a new σ_ε,π) reuses the compiled rollout instead of recompiling (~7 s).
    """
    return _value_and_grad_fn(type(like), spec)


@functools.lru_cache(maxsize=16)
def _value_and_grad_fn(kind: type, spec: RolloutSpec) -> Callable:
    import jax

    def objective(vec, like, model, m0, s0, obs_var=None):
        return expected_return(controllers.unflatten(vec, like), model, m0, s0, spec, obs_var)

    return jax.jit(jax.value_and_grad(objective))


PAD_STEP = 100  # training points per compiled rollout shape (n is padded up to a multiple of this)


def padded(model: GPPosterior, step: int = PAD_STEP) -> GPPosterior:
    """``model`` with n rounded up to a multiple of ``step`` by points of zero weight.

    A training point enters every moment (Eqs. (3-10)-(3-18)) only through its entries of
    beta = K^-1 y and of iK, so points with beta = 0 and zero rows and columns of iK (placed on
    the first input, to keep every kernel value finite) change no prediction and no gradient.
    A growing data set then reuses one compiled rollout per ``step`` points instead of
    compiling a new one after every trial (10-30 s each; cart-pole, H = 40).
    """
    n = int(np.shape(model.X)[0])
    extra = -n % int(step)
    if extra == 0:
        return model
    X = np.concatenate([np.asarray(model.X), np.repeat(np.asarray(model.X)[:1], extra, axis=0)])
    beta = np.pad(np.asarray(model.beta), ((0, 0), (0, extra)))
    iK = None if model.iK is None else np.pad(np.asarray(model.iK), ((0, 0), (0, extra), (0, extra)))
    return model._replace(X=X, beta=beta, iK=iK)


def _memory_maps() -> tuple[int, int] | None:
    """(memory mappings of this process, the kernel's vm.max_map_count); None off Linux."""
    try:
        with open("/proc/self/maps") as f:
            used = sum(1 for _ in f)
        with open("/proc/sys/vm/max_map_count") as f:
            return used, int(f.read())
    except (OSError, ValueError):
        return None


def release_compiled_if_crowded(fraction: float = 0.6) -> bool:
    """Drop every compiled rollout when this process uses over ``fraction`` of its allowed
    memory mappings; returns whether it did.

    XLA's CPU JIT keeps each compiled executable in ~1,500 mappings (measured: one cart-pole
    rollout, H = 40), and JAX keeps every executable it ever compiled. A process that learns
    many differently shaped problems (an experiment with many learning runs) reached the
    default limit of 65,530 and aborted with "LLVM ERROR: Unable to allocate section memory".
    Recompiling costs seconds; the abort loses the run.
    """
    counts = _memory_maps()
    if counts is None or counts[0] <= fraction * counts[1]:
        return False
    import gc

    import jax

    _value_and_grad_fn.cache_clear()
    jax.clear_caches()
    gc.collect()
    after = _memory_maps()
    log.info("released compiled rollouts: %d of %d memory mappings in use, %s after", counts[0], counts[1],
             after[0] if after else "?")
    return True


class SearchProgress(NamedTuple):
    """Where a policy search is: after ``iteration`` of at most ``max_iterations`` L-BFGS
    iterations, the lowest predicted cost so far, wall seconds since it started."""

    iteration: int
    max_iterations: int
    best_cost: float
    seconds: float

    @property
    def eta_seconds(self) -> float:
        """Seconds left at the pace so far if the search runs all its iterations (an upper
        estimate: L-BFGS often converges earlier)."""
        if self.iteration <= 0:
            return float("nan")
        return self.seconds / self.iteration * max(0, self.max_iterations - self.iteration)


class _Iterations:
    """The search's per-iteration callback: progress reports and the flat rule
    (:func:`optimise_policy`'s ``flat_iters``); ``best["f"]`` is the lowest cost so far."""

    def __init__(self, best: dict, max_iter: int, start: float, progress: Callable[[SearchProgress], None] | None,
                 flat_iters: int, flat_fraction: float) -> None:
        self.best, self.max_iter, self.start, self.progress = best, max_iter, start, progress
        self.flat_iters, self.flat_fraction = flat_iters, flat_fraction
        self.k = 0
        self.bests = [best["f"]]  # the lowest predicted cost after each iteration (index 0: the start)

    def __call__(self, xk: np.ndarray) -> None:
        self.k += 1
        f = self.best["f"]
        if self.progress is not None:
            self.progress(SearchProgress(self.k, self.max_iter, float(f), time.perf_counter() - self.start))
        self.bests.append(f)
        if self.flat_iters > 0 and self.k >= self.flat_iters:
            before = self.bests[-1 - self.flat_iters]
            if before - f <= self.flat_fraction * abs(before):
                raise _Flat


def optimise_policy(policy0: controllers.ControllerParams, model: GPPosterior, m0: np.ndarray,
                    s0: np.ndarray, spec: RolloutSpec, *, max_iter: int = 150, max_seconds: float = 0.0,
                    progress: Callable[[SearchProgress], None] | None = None,
                    should_stop: Callable[[], None] | None = None,
                    obs_var: np.ndarray | None = None, flat_iters: int = 0,
                    flat_fraction: float = 0.0, pad_step: int = PAD_STEP,
                    optimizer: str = "lbfgsb") -> PolicySearchResult:
    """Minimise J(ψ) from ``policy0``; returns the best finite policy found.

    ``optimizer``: ``lbfgsb`` keeps the log length-scales in ``controllers.LOG_ELL_RANGE``
    and runs ``max_iter`` L-BFGS-B iterations; ``lbfgsb_unbounded`` runs them without bounds;
    ``minimize`` runs ``max_iter`` line searches of the toolbox's BFGS, unbounded
    (:data:`OPTIMIZERS`).

    ``max_seconds`` > 0 ends the search at the first objective evaluation after that many
    wall seconds, keeping the best policy so far: an online learner's plant waits for the
    search, and its last iterations gain little (cart-pole relearning, n = 300: J 30.67 ->
    11.47 in 5 iterations, 11.38 after 100, 123 s). The clock starts after the first
    evaluation, which compiles the rollout for a new model size (10-30 s under load).
    ``should_stop`` is called before every objective evaluation; an exception it
    raises aborts the search (a node shutting down must not wait for it).
    ``obs_var`` [D]: measurement-noise variance of the controller's input in the rollout
    (None: the model's sn²/2, ``rollout.propagate``).
    ``flat_iters`` > 0 ends the search after an iteration when its lowest predicted cost fell
    by at most ``flat_fraction`` of itself over the last ``flat_iters`` iterations: L-BFGS's
    own tolerance (a relative change of ~1e-9 per iteration) lets a search that stopped
    improving run its whole iteration budget.
    ``pad_step``: the model's training points are padded up to a multiple of it
    (:func:`padded`), one compiled rollout per multiple.
    """
    import jax.numpy as jnp

    from ros2_pilco.core.backend import enable_jax_x64

    if optimizer not in OPTIMIZERS:
        raise ValueError(f"unknown policy optimizer {optimizer!r}; known: {', '.join(OPTIMIZERS)}")
    enable_jax_x64()
    start = time.perf_counter()
    release_compiled_if_crowded()
    fg = value_and_grad_fn(policy0, spec)
    jlike = type(policy0)(*(jnp.asarray(a, dtype=float) for a in policy0))
    jmodel = GPPosterior(*(None if a is None else jnp.asarray(a) for a in padded(model, pad_step)))
    jm0, js0 = jnp.asarray(m0, dtype=float), jnp.asarray(s0, dtype=float)
    jnoise = None if obs_var is None else jnp.asarray(obs_var, dtype=float)
    best = {"f": np.inf, "x": None}
    count = {"n": 0}

    def fun(x: np.ndarray) -> tuple[float, np.ndarray]:
        if should_stop is not None:
            should_stop()
        if max_seconds > 0 and best["x"] is not None and time.perf_counter() - clock["t0"] > max_seconds:
            raise _BudgetSpent
        count["n"] += 1
        f, g = fg(jnp.asarray(x), jlike, jmodel, jm0, js0, jnoise)
        f, g = float(f), np.asarray(g, dtype=float)
        if not (np.isfinite(f) and np.all(np.isfinite(g))):
            return (float("nan"), g) if optimizer == "minimize" else (1e6, np.zeros_like(x))
        if f < best["f"]:
            best["f"], best["x"] = f, np.array(x)
        return f, g

    lo, hi = controllers.search_bounds(policy0)
    x0 = np.clip(controllers.flatten(policy0), lo, hi)
    clock = {"t0": np.inf}
    f0, _ = fun(x0)
    clock["t0"] = time.perf_counter()
    callback = _Iterations(best, int(max_iter), start, progress, flat_iters, flat_fraction)

    try:
        iterations, message = _run_optimizer(optimizer, fun, x0, f0, Bounds(lo, hi), int(max_iter), callback)
    except _BudgetSpent:
        iterations, message = callback.k, f"wall-time budget of {max_seconds:g} s spent"
    except _Flat:
        iterations, message = callback.k, f"flat: J fell by <= {flat_fraction:g} of itself in {flat_iters} iterations"
    if best["x"] is None:
        raise PolicySearchError("policy search saw no finite expected return (model or policy ill-conditioned)")
    policy = controllers.unflatten(best["x"], policy0)
    return PolicySearchResult(policy=policy, predicted_cost=best["f"], initial_cost=f0,
                              iterations=iterations, evaluations=count["n"],
                              seconds=time.perf_counter() - start, message=message)


def _run_optimizer(optimizer: str, fun: Callable, x0: np.ndarray, f0: float, bounds: Bounds, max_iter: int,
                   callback: Callable[[np.ndarray], None]) -> tuple[int, str]:
    """Run ``optimizer`` on ``fun`` from ``x0`` (where it is worth ``f0``); (iterations, message)."""
    if optimizer == "minimize":
        if not np.isfinite(f0):
            raise PolicySearchError("policy search: the initial policy's expected return is not finite")
        _, _, searches = toolbox_minimize(fun, x0, max_iter, callback=callback)
        return searches, f"{searches} line searches"
    # maxls 50 (scipy's default 20): along the first search direction of a GP-controller policy
    # (cart-pole relearning, sparse model, σ_ε,π = 0.04) J rose from 9.15 to 17.8 within a step of
    # 1e-3, and the line search gave up after 20 evaluations with no iteration done ("ABNORMAL");
    # with 50 the same search ran its 100 iterations to J = 8.31.
    res = minimize(fun, x0, jac=True, method="L-BFGS-B", callback=callback,
                   bounds=None if optimizer == "lbfgsb_unbounded" else bounds,
                   options={"maxiter": max_iter, "maxcor": 20, "maxls": 50})
    return int(res.nit), str(res.message)
