"""The PILCO learning steps of Algorithm 3.1, shared by the offline loop and the learner node.

``PilcoSession`` holds the data of a learning session, the GP dynamics model
and the policy, and performs the two learning steps: (2) train the GP model on
all data (evidence maximisation, Section 2-2-3; sparse above M points,
Section 3-5-3) and (3) optimise the policy through the moment-matching rollout
(Section 3-3-3). Applying the policy to a system (step 4) is the caller's job:
the simulated loop in :mod:`ros2_pilco.core.learning.offline` or the ROS learner node.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from typing import Any

import numpy as np

from ros2_pilco.core.config.scenario import Scenario
from ros2_pilco.core.gp.model import GPHyper, GPPosterior
from ros2_pilco.core.policy import controllers
from ros2_pilco.core.policy.deployable import Policy
from ros2_pilco.core.prediction.cost import CostSpec, cartpole_cost, point_cost, quadratic_target_cost
from ros2_pilco.core.prediction.features import StateLayout
from ros2_pilco.core.prediction.rollout import RolloutSpec
from ros2_pilco.core.prediction.trig import augment
from ros2_pilco.core.sim.noise import NoiseModel, NoiseSchedule, make_noise
from ros2_pilco.core.storage.dataset import Dataset

log = logging.getLogger(__name__)


# ------------------------------------------------------------------ scenario -> core objects
def state_layout(scn: Scenario) -> StateLayout:
    return StateLayout(scn.state_dim, tuple(scn.angle_idx))


def cost_spec(scn: Scenario) -> CostSpec:
    """The scenario's saturating cost (Eqs. (3-68)-(3-71))."""
    c = scn.cost
    if c.type == "cartpole":
        return cartpole_cost(width=c.width, l=c.pole_length)
    target = [v if v is not None and float(w) > 0 else None for v, w in zip(c.target, c.weights)]
    angles = tuple(scn.angle_idx) if c.augment_angles else ()  # target on z = [x, sin, cos] (App. A-1)
    return quadratic_target_cost(target, [float(w) for w in c.weights], width=c.width, angle_idx=angles)


def measurement_noise(scn: Scenario) -> tuple[NoiseModel, NoiseSchedule | None]:
    """The scenario's measurement-noise model (Eq. (3-2)) and its σ schedule (None if constant)."""
    noise = make_noise(scn.noise.kind, scn.noise.std, **dict(scn.noise.params))
    schedule = NoiseSchedule.parse([scn.noise.std, *scn.noise.schedule]) if scn.noise.schedule else None
    return noise, schedule


def rollout_spec(scn: Scenario) -> RolloutSpec:
    u_max = (float(scn.controller.u_max),) * scn.control_dim
    return RolloutSpec(state_layout(scn), u_max, cost_spec(scn), int(scn.horizon), float(scn.learning.policy_jitter))


def policy_input_variance(scn: Scenario, sigma_pi: float) -> np.ndarray | None:
    """Measurement-noise variance [D] on the controller's input in the rollout (Eq. (3-2)).

    None (``learning.policy_input_noise: model``): the GP model's sn²/2, as the PILCO toolbox's
    release 0.9. That noise also holds what input noise does to the targets, so at σ = 0.04 the
    cart-pole model's θ̇ noise implied 0.13 on the controller's input. ``sigma_pi``: σ_ε,π² on
    every state: the scenario's σ_ε,π, or after a variance trial the σ̂ A-PILCO measured
    (Eq. (7-5)). ``none``: zero, the controller sees the predicted state itself, as the
    toolbox's later ``base/propagated.m`` (its sn² term is commented out).
    Offline at σ = 0.04 neither choice gives better relearned policies; on four online
    relearning models they move the predicted cost of each policy by 0.07-0.24 only.
    """
    mode = scn.learning.policy_input_noise
    if mode == "model":
        return None
    return np.zeros(scn.state_dim) if mode == "none" else np.full(scn.state_dim, float(sigma_pi) ** 2)


def initial_policy(scn: Scenario, rng: np.random.Generator, sigma_pi: float | None = None) -> Policy:
    """A fresh controller initialised as Eq. (4-1), acting on the input features."""
    lay = state_layout(scn)
    cs = scn.controller
    m0, s0 = augment(scn.initial_state.mu0, scn.initial_state.sigma0, lay.angle_idx)
    fi = lay.feature_idx
    mu, S = m0[fi], s0[np.ix_(fi, fi)]
    n_orig = lay.state_dim - lay.n_angles
    ell = np.full(lay.feature_dim, cs.lengthscale_original)
    ell[n_orig:] = cs.lengthscale_augmented
    f = scn.control_dim
    sigma = float(cs.noise_std if sigma_pi is None else sigma_pi)
    if cs.type == "linear":
        params = controllers.init_linear(lay.feature_dim, f, rng)
    elif cs.type == "rbf":
        params = controllers.init_rbf(cs.num_basis, mu, S, f, rng, ell=ell)
    else:
        params = controllers.init_gp_controller(cs.num_basis, mu, S, f, rng, ell=ell, noise_std=sigma)
    return Policy(params, lay, (float(cs.u_max),) * f, sigma_pi=sigma)


def with_sigma_pi(policy: Policy, sigma_pi: float) -> Policy:
    """The same controller with a new fixed σ_ε,π (GP controller, Eq. (3-49)); its actions
    are unchanged (:func:`controllers.gp_controller_with_noise`). Replacing σ_ε,π alone gives
    a different controller: a cart-pole policy predicted at 24.2 under a relearning model is
    predicted at 37.4 of 40 with σ_ε,π 0.01 -> 0.041, so relearning would start from scratch."""
    params = policy.params
    if isinstance(params, controllers.GPControllerParams):
        params = controllers.gp_controller_with_noise(params, sigma_pi)
    return Policy(params, policy.layout, policy.u_max, sigma_pi=float(sigma_pi))


def trial_cost(cost: CostSpec, states: np.ndarray) -> float:
    """Total cost of a trajectory [T+1, D], summed over t = 1..T (as J in Eq. (3-3))."""
    return float(np.sum(point_cost(cost, np.asarray(states, dtype=float)[1:])))


def score_trial(scn: Scenario, states: np.ndarray) -> tuple[float, bool]:
    """(total cost, solved) of a trajectory [T+1, D] under the scenario's cost and success criterion."""
    return trial_cost(cost_spec(scn), states), bool(scn.success.is_solved(states, scn.dt, scn.angle_idx))


# ------------------------------------------------------------------ the session
class PilcoSession:
    """Data, model and policy of one learning session, and the two learning steps."""

    def __init__(self, scenario: Scenario, *, rng: np.random.Generator, sigma_pi: float | None = None,
                 dataset: Dataset | None = None, policy: Policy | None = None) -> None:
        self.scenario = scenario
        self.rng = rng
        self.layout = state_layout(scenario)
        self.spec = rollout_spec(scenario)
        self.cost = self.spec.cost
        self.dataset = dataset if dataset is not None else \
            Dataset(scenario.state_dim, scenario.control_dim, scenario.dt)
        if policy is None:
            policy = initial_policy(scenario, rng, sigma_pi)
        elif sigma_pi is not None and float(sigma_pi) != policy.sigma_pi:
            policy = with_sigma_pi(policy, sigma_pi)
        self.policy: Policy = policy
        self.model: GPPosterior | None = None
        self.hyper: GPHyper | None = None
        self.trials: list[dict[str, Any]] = []
        self._fresh_policy = False  # the policy is a fresh controller's search result (not yet run)

    @property
    def sigma_pi(self) -> float:
        return self.policy.sigma_pi

    # -- data ------------------------------------------------------------------------
    def random_action(self) -> np.ndarray:
        """u ~ U(-u_max, u_max) (Algorithm 3.1, step 1)."""
        u_max = np.asarray(self.policy.u_max)
        return self.rng.uniform(-u_max, u_max)

    def add_trial(self, observations: np.ndarray, actions: np.ndarray, kind: str = "policy",
                  fresh: bool | None = None) -> int:
        """Record a trial's measured states [H+1, D] and actions [H, F]; returns its trial id.

        ``fresh``: a policy trial ran a fresh controller's search result (None: whether the last
        ``optimise_policy`` ended with one; given when trials are replayed from a journal).
        """
        tid = self.dataset.add_trial(observations, actions)
        if kind == "policy":
            fresh = self._fresh_policy if fresh is None else fresh
            self._fresh_policy = False  # this trial ran it
        else:
            fresh = False  # only a policy trial runs the search result
        self.trials.append({"trial_id": tid, "kind": kind, "steps": int(np.shape(actions)[0]),
                            "cost": self.trial_cost(observations), "solved": self.is_solved(observations),
                            "fresh": bool(fresh)})
        return tid

    def stalled(self) -> bool:
        """Whether learning is stuck: the last ``stall_trials`` policy trials, all continuing
        the search of the one before, solved nothing and none lowered the best earlier
        policy-trial cost by ``stall_tolerance`` of it.

        A local optimum of the policy search (a swing that never balances, a balance off the
        centre) keeps giving the same trial cost; continuing from the same controller stays in it.
        A trial that ran a fresh controller's result starts the count anew: that controller
        gets ``stall_trials`` trials to improve. (Offline, seed 6 of the default scenario: when
        every stalled trial explored from a new controller, 10 exploration trials, 27.5-37.2,
        solved nothing; with the count started anew, the second trial after one exploration
        solved, 7.9.)
        """
        k, tol = self.scenario.learning.stall_trials, self.scenario.learning.stall_tolerance
        runs = self._policy_trials()
        if k <= 0 or len(runs) <= k or any(t["solved"] for t in runs):
            return False
        last_fresh = max((i for i, t in enumerate(runs) if t.get("fresh")), default=-1)
        if len(runs) - 1 - last_fresh < k:
            return False
        best_before = min(t["cost"] for t in runs[:-k])
        return min(t["cost"] for t in runs[-k:]) > (1.0 - tol) * best_before

    def _policy_trials(self) -> list[dict[str, Any]]:
        """Records of the trials run with a policy learned in this session (not warm-start,
        random or confirmation trials)."""
        return [t for t in self.trials if t["kind"] == "policy"]

    def trial_cost(self, states: np.ndarray) -> float:
        """Total cost of a trajectory [T+1, D], summed over t = 1..T (as J in Eq. (3-3))."""
        return trial_cost(self.cost, states)

    def is_solved(self, states: np.ndarray) -> bool:
        """The scenario's success criterion over the last ``success.window`` seconds."""
        return self.scenario.success.is_solved(states, self.scenario.dt, self.scenario.angle_idx)

    # -- learning steps ------------------------------------------------------------------
    def train_model(self) -> dict[str, Any]:
        """Step 2: ML-II GP training on all data (warm-started), then the (sparse) posterior."""
        from ros2_pilco.core.backend import enable_jax_x64

        enable_jax_x64()
        from ros2_pilco.core.gp.sparse import make_posterior
        from ros2_pilco.core.gp.training import train_gp

        start = time.perf_counter()
        X, Y = self.dataset.training_data(self.layout.angle_idx)
        ls = self.scenario.learning
        restarts = ls.gp_restarts if self.hyper is None else min(1, ls.gp_restarts)
        hyp, info = train_gp(X, Y, rng=self.rng, restarts=restarts, max_iter=ls.gp_train_iters, init=self.hyper)
        post = make_posterior(X, Y, hyp, max_points=ls.max_pseudo_inputs, rng=self.rng,
                              optimise=ls.pseudo_input_iters > 0, max_iter=max(1, ls.pseudo_input_iters))
        self.hyper, self.model = hyp, post
        seconds = time.perf_counter() - start
        return {"seconds": seconds, "n": int(X.shape[0]), "points": int(post.X.shape[0]),
                "nlml": [float(v) for v in np.atleast_1d(info.get("nlml", []))],
                "noise_std": [float(v) for v in np.exp(np.asarray(hyp.log_sn))]}

    def optimise_policy(self, progress=None, should_stop=None, max_seconds: float | None = None,
                        relearning: bool = False) -> dict[str, Any]:
        """Step 3: minimise the predicted expected return; keep the old policy on failure.

        ``max_seconds``: wall-time budget of each search (None: ``learning.policy_search_seconds``).
        ``relearning``: a relearning session (Section 7-3); its first search also runs from
        fresh controllers (:meth:`relearn_fresh_starts`).
        """
        from ros2_pilco.core.policy.search import PolicySearchError

        if self.model is None:
            raise RuntimeError("train_model() must run before optimise_policy()")
        ls = self.scenario.learning
        searches = _Searches(self, float(ls.policy_search_seconds if max_seconds is None else max_seconds),
                             progress, should_stop)
        try:
            res = searches.run(self.policy.params)
        except PolicySearchError as exc:
            log.error("policy search failed, keeping the previous policy: %s", exc)
            return {"seconds": 0.0, "predicted_cost": float("nan"), "ok": False, "message": str(exc)}
        # every search of this step (a stall's screened fresh start is one): seconds, iterations and
        # evaluations add up
        ran, fresh = [res], False
        starts = self.relearn_fresh_starts(relearning)
        for k in range(starts):
            alt = searches.fresh("relearning search from a fresh controller")
            if alt is None:
                break
            ran.append(alt)
            log.info("policy search: relearning, fresh controller %d of %d: predicted cost %.3f (best so far %.3f, "
                     "%s)", k + 1, starts, alt.predicted_cost, res.predicted_cost,
                     "fresh" if fresh else "from the policy at hand")
            if alt.predicted_cost < res.predicted_cost:
                res, fresh = alt, True
        res, fresh, restarts, explored = self._restart(searches, res, fresh, ran)
        self.policy = Policy(res.policy, self.layout, self.policy.u_max, self.policy.sigma_pi)
        self._fresh_policy = fresh
        return {"seconds": sum(r.seconds for r in ran), "predicted_cost": res.predicted_cost,
                "initial_cost": res.initial_cost, "iterations": sum(r.iterations for r in ran),
                "evaluations": sum(r.evaluations for r in ran), "searches": len(ran), "ok": True,
                "message": res.message, "restarts": restarts, "explored": explored, "fresh": fresh,
                "fresh_starts": starts}

    def _restart(self, searches: _Searches, res: Any, fresh: bool, ran: list) -> tuple[Any, bool, int, bool]:
        """Restarts from fresh controllers (:meth:`_restart_reason`), and on a stall the
        exploration (:meth:`explore_on_stall`): (result, fresh, restarts, explored); every search
        run is appended to ``ran``."""
        ls = self.scenario.learning
        restarts, explored = 0, False
        stalled = self.stalled()
        explore = stalled and self.explore_on_stall()
        while restarts < ls.policy_restarts:
            why = self._restart_reason(res.predicted_cost, stalled and restarts == 0)
            if why is None:
                break
            restarts += 1
            on_stall = stalled and restarts == 1
            alt = searches.fresh("restart of the policy search", ls.stall_fresh_starts if on_stall else 1)
            if alt is None:
                break
            ran.append(alt)
            log.info("policy search: %s; predicted cost %.3f; restart %d from a fresh controller: %.3f",
                     why, res.predicted_cost, restarts, alt.predicted_cost)
            if alt.predicted_cost < res.predicted_cost:
                res, fresh = alt, True
            elif explore and restarts == 1 and alt.predicted_cost <= ls.restart_above * self.spec.horizon:
                # not a fresh result still predicting near the maximum: its search never left the flat
                # part of the saturating cost, and its trial would stay near the start
                log.info("policy search: stalled at a cost above %.2f of the maximum; the next trial explores "
                         "with the fresh controller (predicted %.3f, the continued one %.3f)",
                         ls.stall_explore_above, alt.predicted_cost, res.predicted_cost)
                res, explored, fresh = alt, True, True
        return res, fresh, restarts, explored

    def _screened_fresh_search(self, search, starts: int, budget: float):
        """The best of ``starts`` searches from fresh controllers (Eq. 4-1): each runs
        ``learning.stall_screen_iters`` iterations, the one predicting least the rest of
        ``policy_iters``; its seconds, iterations and evaluations are those of all of them, and
        together they keep to the one wall-time ``budget`` of a search (0: none).

        What ends a stall is a fresh controller whose search finds a lower basin on the model
        the stalled trials built (two stalled RBF-10 seeds: one restart each, predicting 27.6 and
        15.5 against the stall's 30-35, solved two trials later). One fresh start finds one
        basin; screening several costs less than running each in full.
        """
        ls = self.scenario.learning
        tried: list = []

        def left() -> float:  # what is left of the budget (spent: the search stops at its first evaluations)
            return max(budget - sum(r.seconds for r in tried), 1e-9) if budget > 0 else 0.0

        for k in range(starts):
            res = search(initial_policy(self.scenario, self.rng, self.sigma_pi).params, ls.stall_screen_iters, left())
            log.info("policy search: fresh controller %d of %d after %d iterations: predicted cost %.3f",
                     k + 1, starts, res.iterations, res.predicted_cost)
            tried.append(res)
        best = min(tried, key=lambda r: r.predicted_cost)
        rest = search(best.policy, ls.policy_iters - ls.stall_screen_iters, left())
        return dataclasses.replace(rest, initial_cost=best.initial_cost,
                                   iterations=sum(r.iterations for r in tried) + rest.iterations,
                                   evaluations=sum(r.evaluations for r in tried) + rest.evaluations,
                                   seconds=sum(r.seconds for r in tried) + rest.seconds)

    def relearn_fresh_starts(self, relearning: bool) -> int:
        """Searches from fresh controllers (Eq. 4-1) beside the one from the policy at hand: in
        the first policy search of a relearning session, ``apilco.relearn_fresh_starts``; the
        lowest predicted cost wins.

        Relearning starts from the old policy (Fig. 7-7), and a search continued from it stays
        in its local optimum. An online first session often ends with a slow swing-up (it stops
        at the first solved trial); on the relearning model of such a run (σ = 0.04, its first
        session's trials and four warm-start trials) the search from the old policy predicted
        14.9 (17.0 over 60 trials), two of three from fresh controllers 8.5 and 8.0 (11.0, 12.8);
        on two other runs' models the search from the old policy still predicted lowest. Later
        searches continue from the winner.
        """
        if not relearning or self._policy_trials():
            return 0
        return int(self.scenario.apilco.relearn_fresh_starts)

    def explore_on_stall(self) -> bool:
        """Whether a stall is worth an exploration trial: its best policy trial costs more than
        ``stall_explore_above`` of the maximum H.

        The model of a stalled session knows only the region its controller keeps visiting. In
        the spinning first session of a flagship run (11 trials, the pole turning through the
        top, 29 of 40) it predicted 34.9-38.3 for five controllers that swing up and balance
        (8.7-11.8 measured, learned in other runs), so no search on it could prefer them, and
        the lower prediction kept the spin at every trial. Running the fresh controller's
        search result instead gives the model data from elsewhere; a controller that costs more
        than half the maximum has not swung up and balanced, so little is lost by leaving it.
        """
        runs = self._policy_trials()
        best = min((t["cost"] for t in runs), default=float("inf"))
        return best > self.scenario.learning.stall_explore_above * self.spec.horizon

    def _restart_reason(self, predicted: float, stalled: bool) -> str | None:
        """Why a policy search result is worth a new start from a fresh controller (Eq. 4-1), or None.

        A saturating cost (Eq. (3-68)) is flat where the predicted state stays far from the
        target: a controller whose rollout never leaves that region gets no gradient and the
        search stops where it started (J = 39.34-39.48 of 40 in all of a search's iterations).
        And a search continued from a controller stuck in a local optimum (``stalled``) stays
        there (an online session at trial costs 25.6-26.4 for 10 trials).
        """
        ls, horizon = self.scenario.learning, self.spec.horizon
        if predicted > ls.restart_above * horizon:
            return f"above {ls.restart_above:.2f} of the maximum {horizon}"
        if stalled:
            costs = [round(t["cost"], 2) for t in self._policy_trials()[-ls.stall_trials:]]
            return f"learning stalled (last policy trial costs {costs})"
        return None

    def model_arrays(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """(arrays, meta) of the GP model for persistence and the GPModel message."""
        if self.model is None:
            raise RuntimeError("no model trained yet")
        return model_arrays(self.model, self.layout, self.scenario.control_dim, self.sigma_pi)


class _Searches:
    """The policy searches of one step 3 on the session's model, with one wall-time budget per
    search, the caller's progress and stop callbacks and the controller input noise."""

    def __init__(self, pilco: PilcoSession, budget: float, progress: Any, should_stop: Any) -> None:
        self.pilco, self.budget, self.progress, self.should_stop = pilco, budget, progress, should_stop

    def run(self, params: Any, iters: int | None = None, seconds: float | None = None) -> Any:
        from ros2_pilco.core.policy.search import optimise_policy

        p, scn = self.pilco, self.pilco.scenario
        return optimise_policy(params, p.model, scn.initial_state.mu0, scn.initial_state.sigma0, p.spec,
                               max_iter=scn.learning.policy_iters if iters is None else iters,
                               max_seconds=self.budget if seconds is None else seconds,
                               progress=self.progress, should_stop=self.should_stop,
                               obs_var=policy_input_variance(scn, p.sigma_pi),
                               flat_iters=scn.learning.policy_flat_iters,
                               flat_fraction=scn.learning.policy_flat_fraction,
                               pad_step=scn.learning.policy_pad_points,
                               optimizer=scn.learning.policy_optimizer)

    def fresh(self, what: str, starts: int = 1) -> Any:
        """The search from a fresh controller (Eq. 4-1), or the best of ``starts`` screened
        ones (:meth:`PilcoSession._screened_fresh_search`); None (logged) if it failed."""
        from ros2_pilco.core.policy.search import PolicySearchError

        p = self.pilco
        try:
            if starts > 1:
                return p._screened_fresh_search(self.run, starts, self.budget)
            return self.run(initial_policy(p.scenario, p.rng, p.sigma_pi).params)
        except PolicySearchError as exc:
            log.warning("%s failed: %s", what, exc)
            return None


def model_arrays(model: GPPosterior, layout: StateLayout, action_dim: int,
                 sigma_pi: float) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """(arrays, meta) of a GP model for persistence and the GPModel message; ``sigma_pi`` is
    the noise the monitor is to expect with it (``GPModel.sigma_pi``)."""
    arrays = {k: np.asarray(v, dtype=float) for k, v in model._asdict().items() if v is not None}
    meta = {"state_dim": layout.state_dim, "angle_idx": list(layout.angle_idx), "action_dim": int(action_dim),
            "sigma_pi": float(sigma_pi)}
    return arrays, meta
