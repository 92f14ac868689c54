"""`ros2-pilco bench`: speed figures of the learner's hot paths and of the controller.

Each figure is printed for people and as one JSON line (``{"bench": ...}``)
for machines. Targets are reported beside the measurement, never asserted.
"""

from __future__ import annotations

import json
import time
from typing import Any, Callable

import numpy as np

from ros2_pilco.core.config.scenario import load_scenario


def _emit(record: dict[str, Any], text: str) -> None:
    print(text, flush=True)
    print(json.dumps({"bench": record.pop("bench"), **record}), flush=True)


def _best_of(fn: Callable[[], Any], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def _cartpole_data(n: int, rng: np.random.Generator, controller: str = "rbf", basis: int = 10):
    """n transitions of the cart-pole under random actions (trials of H = 40 from x0 ~ N(0, 0.1^2 I)).

    The session's policy is a fresh ``controller`` with ``basis`` basis functions (RBF-10 is the
    thesis's and the toolbox's size; the cart-pole scenario's default is GP-100).
    """
    from ros2_pilco.core.learning.session import PilcoSession
    from ros2_pilco.core.sim.system import SimulatedSystem, collect_random

    scn = load_scenario("cartpole").with_overrides({"controller.type": controller, "controller.num_basis": basis})
    session = PilcoSession(scn, rng=rng)
    X, Y = collect_random(session, SimulatedSystem(scn, rng), n)
    return scn, session, X, Y


def bench_rollout(n: int, repeat: int, controller: str = "rbf", basis: int = 10, candidates: int = 1) -> None:
    import jax.numpy as jnp

    from ros2_pilco.core.gp.model import GPHyper, posterior
    from ros2_pilco.core.policy import controllers
    from ros2_pilco.core.policy.search import value_and_grad_fn

    rng = np.random.default_rng(0)
    scn, session, X, Y = _cartpole_data(n, rng, controller, basis)
    e = Y.shape[1]
    hyp = GPHyper(np.log(np.std(X, 0))[None].repeat(e, 0), np.log(np.std(Y, 0)), np.log(np.std(Y, 0) / 10))
    post = posterior(X, Y, hyp)
    pol = session.policy.params
    fg = value_and_grad_fn(pol, session.spec)
    args = (jnp.asarray(controllers.flatten(pol)), type(pol)(*(jnp.asarray(a, dtype=float) for a in pol)),
            type(post)(*(jnp.asarray(a) for a in post)),
            jnp.asarray(scn.initial_state.mu0), jnp.asarray(scn.initial_state.sigma0))
    t0 = time.perf_counter()
    fg(*args)[1].block_until_ready()
    compile_s = time.perf_counter() - t0
    best = _best_of(lambda: fg(*args)[1].block_until_ready(), repeat)
    reference = n == 300 and (controller, basis) == ("rbf", 10)
    _emit({"bench": "rollout_value_grad", "n": n, "horizon": scn.horizon, "controller": controller, "basis": basis,
           "seconds": best, "compile_seconds": compile_s, "target_seconds": 0.15 if reference else None},
          f"rollout value+grad  n={n:4d} H={scn.horizon} {controller.upper()}-{basis}: {best:.3f} s "
          f"(compile {compile_s:.1f} s){'  target <= 0.15 s' if reference else ''}")
    if candidates > 1:
        _bench_candidates(fg, args, candidates, best, repeat, n, controller, basis)


def _bench_candidates(fg, args, k: int, one_s: float, repeat: int, n: int, controller: str, basis: int) -> None:
    """K controllers' value+grad as one ``jax.vmap`` call, against K times one call.

    The policy search could run its fresh starts and restarts this way; the figure says whether
    batching pays on this machine (target: K = 4 in at most 2x the time of one).
    """
    import jax

    vec = args[0]
    vecs = vec[None] * (1.0 + 0.01 * jax.random.normal(jax.random.PRNGKey(0), (k, vec.shape[0])))
    batched = jax.jit(jax.vmap(fg, in_axes=(0, None, None, None, None)))
    t0 = time.perf_counter()
    batched(vecs, *args[1:])[1].block_until_ready()
    compile_s = time.perf_counter() - t0
    best = _best_of(lambda: batched(vecs, *args[1:])[1].block_until_ready(), repeat)
    ratio = best / one_s
    _emit({"bench": "rollout_value_grad_candidates", "n": n, "candidates": k, "controller": controller,
           "basis": basis, "seconds": best, "ratio_to_one": ratio, "compile_seconds": compile_s,
           "target_ratio": 2.0},
          f"rollout value+grad  n={n:4d} {controller.upper()}-{basis}, {k} candidates in one vmap: {best:.3f} s "
          f"= x{ratio:.2f} one (compile {compile_s:.1f} s)  target <= x2")


def bench_gp_training(n: int, repeat: int, max_iter: int) -> None:
    from ros2_pilco.core.gp.training import train_gp

    rng = np.random.default_rng(1)
    _, _, X, Y = _cartpole_data(n, rng)
    res = {}
    for batched in (True, False):
        res[batched] = _best_of(lambda: train_gp(X, Y, rng=np.random.default_rng(2), restarts=0,
                                                 max_iter=max_iter, batched=batched), repeat)
    speedup = res[False] / res[True]
    _emit({"bench": "gp_training", "n": n, "E": Y.shape[1], "max_iter": max_iter, "batched_seconds": res[True],
           "one_at_a_time_seconds": res[False], "speedup": speedup, "target_speedup": 3.0 if n == 1000 else None},
          f"GP training E={Y.shape[1]} n={n:4d} ({max_iter} iters): batched {res[True]:.2f} s, "
          f"one output at a time {res[False]:.2f} s, speed-up x{speedup:.2f}")


def bench_policy_action(repeat: int) -> None:
    from ros2_pilco.core.learning.session import PilcoSession

    scn = load_scenario("cartpole")
    for kind, basis in (("rbf", 10), ("gp", 10), ("gp", 100)):
        over = {"controller.type": kind, "controller.num_basis": basis}
        session = PilcoSession(scn.with_overrides(over), rng=np.random.default_rng(0))
        y = np.array([0.1, 0.0, 0.2, 3.0])
        k = 2000
        best = _best_of(lambda: [session.policy.action(y) for _ in range(k)], repeat) / k
        _emit({"bench": "policy_action", "controller": kind, "basis": basis, "seconds": best},
              f"policy evaluation per action ({kind.upper()}-{basis}, numpy): {best * 1e6:.1f} us")


def run(quick: bool = False) -> int:
    from ros2_pilco.core.backend import enable_jax_x64

    enable_jax_x64()
    repeat = 2 if quick else 5
    bench_policy_action(repeat)
    for n in (100, 300):
        bench_rollout(n, repeat, candidates=4)
    bench_rollout(300, repeat, "gp", 100)  # the cart-pole scenario's default controller
    for n in ((300,) if quick else (300, 1000)):
        bench_gp_training(n, 1 if quick else 2, max_iter=50 if quick else 100)
    return 0
