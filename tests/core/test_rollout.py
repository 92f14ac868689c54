"""Rollout (Eq. 3-9 chain) and policy search: consistency, gradients, descent."""

import dataclasses
import os

import numpy as np
import pytest

from ros2_pilco.core.backend import enable_jax_x64

enable_jax_x64()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from ros2_pilco.core.config.scenario import load_scenario  # noqa: E402
from ros2_pilco.core.gp.model import GPHyper, posterior, predict  # noqa: E402
from ros2_pilco.core.learning.session import PilcoSession, policy_input_variance  # noqa: E402
from ros2_pilco.core.policy import controllers  # noqa: E402
from ros2_pilco.core.policy import search as policy_search  # noqa: E402
from ros2_pilco.core.policy.search import optimise_policy  # noqa: E402
from ros2_pilco.core.prediction.rollout import expected_return, observation_variance, propagate, rollout, state_action  # noqa: E402
from ros2_pilco.core.prediction.trig import augment, augment_point  # noqa: E402


def _cartpole_model(rng, n=60, noise=1e-3):
    """A GP model trained-free on random cart-pole transitions (fixed sensible hypers)."""
    from ros2_pilco.core.sim.system import SimulatedSystem, collect_random

    scn = load_scenario("cartpole").with_overrides({"controller.type": "rbf", "controller.num_basis": 4,
                                                    "horizon": 12})
    session = PilcoSession(scn, rng=rng)
    X, Y = collect_random(session, SimulatedSystem(scn, rng), n)
    e = Y.shape[1]
    hyp = GPHyper(np.log(np.std(X, 0) + 0.5)[None].repeat(e, 0), np.log(np.std(Y, 0) + 1e-3),
                  np.full(e, np.log(noise)))
    return scn, session, posterior(X, Y, hyp)


def test_propagate_numpy_and_jax_agree_and_are_valid_gaussians():
    rng = np.random.default_rng(0)
    scn, session, post = _cartpole_model(rng)
    m = np.array([0.1, -0.2, 0.3, 0.5])
    s = np.diag([0.02, 0.03, 0.04, 0.05]) + 0.005
    m1, s1 = propagate(m, s, post, session.policy.params, session.spec)
    jm1, js1 = jax.jit(lambda m, s: propagate(m, s, type(post)(*map(jnp.asarray, post)),
                                              controllers.RBFParams(*map(jnp.asarray, session.policy.params)),
                                              session.spec))(jnp.asarray(m), jnp.asarray(s))
    np.testing.assert_allclose(m1, np.asarray(jm1), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(s1, np.asarray(js1), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(s1, s1.T)
    assert np.linalg.eigvalsh(s1).min() > 0


def test_state_action_joint_matches_monte_carlo_under_measurement_noise():
    """p(z_t, u_t) (Eq. (3-31)) against 2e5 samples of x ~ N(m, s), u = S(pi(x + eps)): the
    action's covariance with the *true* state is what the controller's noisy view leaves of
    it.  The noisy covariance in its place would be ~2x too large here, as the noise
    variance is comparable to the state's."""
    rng = np.random.default_rng(3)
    scn, session, _ = _cartpole_model(rng)
    p = session.policy.params
    params = controllers.RBFParams(p.centres, 2.0 * rng.standard_normal(p.weights.shape), np.zeros_like(p.log_ell))
    policy = dataclasses.replace(session.policy, params=params)
    m = np.array([0.1, -0.2, 0.3, 2.8])
    s = 0.05 * (np.diag([0.02, 0.03, 0.04, 0.05]) + 0.005)
    noise = np.full(4, 0.004)
    mj, sj = state_action(m, s, params, session.spec, noise)
    n = 200_000
    x = rng.multivariate_normal(m, s, n)
    u = policy.action(x + rng.standard_normal(x.shape) * np.sqrt(noise))
    samples = np.column_stack([augment_point(x, session.layout.angle_idx), u])
    dz = session.layout.full_dim
    mc_cov = np.cov(samples.T)
    np.testing.assert_allclose(mj[dz:], samples[:, dz:].mean(0), rtol=0.01)
    # the action variance carries the Gaussian approximation of the sin/cos features (Eq.)
    np.testing.assert_allclose(sj[dz:, dz:], mc_cov[dz:, dz:], rtol=0.2)
    cross, mc_cross = sj[:dz, dz], mc_cov[:dz, dz]
    se = np.sqrt(np.diag(mc_cov)[:dz] * mc_cov[dz, dz] / n)
    # exact (Stein's lemma) for the plain states; the angle and its sin/cos carry Eq. (A-13)'s approximation
    plain = [i for i in range(scn.state_dim) if i not in session.layout.angle_idx]
    tol = np.full(dz, 0.15 * np.abs(mc_cross).max())
    tol[plain] = 4 * se[plain] + 0.05 * np.abs(mc_cross).max()
    assert np.all(np.abs(cross - mc_cross) < tol), (cross, mc_cross)
    np.testing.assert_allclose(sj[:dz, :dz], mc_cov[:dz, :dz], rtol=0.05, atol=1e-5)


def test_propagate_with_vanishing_uncertainty_equals_point_prediction():
    """As s -> 0 (and no measurement noise) the moments collapse to x + mu_Delta(features(x), S(pi(x)))."""
    rng = np.random.default_rng(1)
    scn, session, post = _cartpole_model(rng, noise=1e-6)
    m = np.array([0.05, 0.1, -0.4, 0.7])
    m1, s1 = propagate(m, 1e-12 * np.eye(4), post, session.policy.params, session.spec)
    u = session.policy.action(m)
    mean, _ = predict(post, session.layout.gp_inputs(m, u))
    np.testing.assert_allclose(m1, m + mean, rtol=1e-5, atol=1e-7)


def test_controller_input_noise_is_the_models_unless_given():
    """``obs_var`` None is the model's sn²/2; a given one changes the step and the expected
    return, in NumPy, in JAX and through the policy search's jitted objective."""
    rng = np.random.default_rng(5)
    scn, session, post = _cartpole_model(rng, noise=0.05)
    m, s = np.array([0.1, -0.2, 0.3, 0.5]), np.diag([0.02, 0.03, 0.04, 0.05])
    own = propagate(m, s, post, session.policy.params, session.spec)
    same = propagate(m, s, post, session.policy.params, session.spec, observation_variance(post))
    more = propagate(m, s, post, session.policy.params, session.spec, np.full(4, 0.3 ** 2))
    for a, b in zip(own, same):
        np.testing.assert_allclose(a, b, rtol=1e-12)
    assert np.abs(more[1] - own[1]).max() > 1e-4
    # the session passes σ_ε,π² on every state with policy_input_noise: sigma_pi
    assert policy_input_variance(scn, 0.04) is None
    scn2 = scn.with_overrides({"learning.policy_input_noise": "sigma_pi"})
    np.testing.assert_allclose(policy_input_variance(scn2, 0.04), np.full(4, 0.04 ** 2))
    # none: the controller sees the predicted state itself, as the toolbox's later propagated.m
    scn3 = scn.with_overrides({"learning.policy_input_noise": "none"})
    np.testing.assert_array_equal(policy_input_variance(scn3, 0.04), np.zeros(4))
    clean = propagate(m, s, post, session.policy.params, session.spec, policy_input_variance(scn3, 0.04))
    assert all(np.all(np.isfinite(a)) for a in clean) and np.abs(clean[1] - own[1]).max() > 1e-6
    spec, like = session.spec, session.policy.params
    vec, m0, s0 = controllers.flatten(like), scn.initial_state.mu0, scn.initial_state.sigma0
    fg = policy_search.value_and_grad_fn(like, spec)
    j_own, _ = fg(jnp.asarray(vec), like, post, m0, s0)
    j_more, g_more = fg(jnp.asarray(vec), like, post, m0, s0, jnp.full(4, 0.3 ** 2))
    assert float(j_own) == pytest.approx(float(expected_return(like, post, m0, s0, spec)), rel=1e-10)
    assert float(j_more) == pytest.approx(float(expected_return(like, post, m0, s0, spec, np.full(4, 0.09))),
                                          rel=1e-10)
    assert float(j_more) != pytest.approx(float(j_own), rel=1e-6) and np.all(np.isfinite(g_more))


def test_rollout_gradient_matches_central_finite_differences():
    rng = np.random.default_rng(2)
    scn, session, post = _cartpole_model(rng)
    like = session.policy.params
    jpost = type(post)(*map(jnp.asarray, post))
    m0, s0 = jnp.asarray(scn.initial_state.mu0), jnp.asarray(scn.initial_state.sigma0)

    def J(vec):
        return expected_return(controllers.unflatten(vec, like), jpost, m0, s0, session.spec)

    v = jnp.asarray(controllers.flatten(like))
    g = np.asarray(jax.jit(jax.grad(J))(v))
    Jj = jax.jit(J)
    idx = rng.choice(v.shape[0], size=12, replace=False)
    h = 1e-5
    for i in idx:
        e = jnp.zeros_like(v).at[i].set(h)
        fd = (float(Jj(v + e)) - float(Jj(v - e))) / (2 * h)
        assert abs(fd - g[i]) <= 1e-4 * max(abs(fd), 1e-3), (i, fd, g[i])


def test_rollout_costs_are_in_unit_interval_and_policy_search_descends():
    rng = np.random.default_rng(3)
    scn, session, post = _cartpole_model(rng)
    ms, ss, cs, vs = rollout(session.policy.params, post, scn.initial_state.mu0, scn.initial_state.sigma0,
                             session.spec)
    assert ms.shape == (session.spec.horizon + 1, 4) and ss.shape == (session.spec.horizon + 1, 4, 4)
    assert np.all((np.asarray(cs) >= 0) & (np.asarray(cs) <= 1)) and np.all(np.asarray(vs) >= 0)
    res = optimise_policy(session.policy.params, post, scn.initial_state.mu0, scn.initial_state.sigma0,
                          session.spec, max_iter=15)
    assert np.isfinite(res.predicted_cost)
    assert res.predicted_cost < res.initial_cost - 1e-3
    # the log length-scales stay in their range; a start outside it is brought back into it
    lo, hi = controllers.LOG_ELL_RANGE
    wide = session.policy.params._replace(log_ell=np.full_like(session.policy.params.log_ell, 20.0))
    out = optimise_policy(wide, post, scn.initial_state.mu0, scn.initial_state.sigma0, session.spec, max_iter=3)
    for r in (res, out):
        assert np.all((np.asarray(r.policy.log_ell) >= lo) & (np.asarray(r.policy.log_ell) <= hi))
    # the returned policy really has the reported cost
    again = float(expected_return(res.policy, post, scn.initial_state.mu0, scn.initial_state.sigma0, session.spec))
    assert again == pytest.approx(res.predicted_cost, rel=1e-9)


def test_the_toolbox_optimiser_descends_and_counts_line_searches():
    """``optimizer="minimize"``: the toolbox's BFGS descends, runs max_iter line searches and
    keeps the policy whose cost it reports."""
    rng = np.random.default_rng(3)
    scn, session, post = _cartpole_model(rng)
    args = (post, scn.initial_state.mu0, scn.initial_state.sigma0, session.spec)
    seen = []
    res = optimise_policy(session.policy.params, *args, max_iter=6, optimizer="minimize", progress=seen.append)
    assert res.iterations == 6 and res.message == "6 line searches" and [p.iteration for p in seen] == list(range(1, 7))
    assert res.evaluations > res.iterations and res.predicted_cost < res.initial_cost - 1e-3
    again = float(expected_return(res.policy, post, *args[1:]))
    assert again == pytest.approx(res.predicted_cost, rel=1e-9)
    with pytest.raises(ValueError, match="unknown policy optimizer"):
        optimise_policy(session.policy.params, *args, max_iter=1, optimizer="cg")


def test_the_jitter_is_added_to_the_action_variance_before_the_saturation():
    """learning.policy_jitter (the toolbox's gp2.m: 1e-6) enters the rollout spec and adds to
    the controller's pre-saturation action variance only; J moves by a little."""
    from ros2_pilco.core.learning.session import rollout_spec
    from ros2_pilco.core.prediction.saturation import saturation_moments

    rng = np.random.default_rng(4)
    scn, session, post = _cartpole_model(rng)
    jittered = rollout_spec(scn.with_overrides({"learning.policy_jitter": 1e-3}))
    assert session.spec.action_jitter == 0.0 and jittered.action_jitter == 1e-3
    m, s, noise = np.array([0.1, -0.2, 0.3, 0.5]), np.diag([0.02, 0.03, 0.04, 0.05]), np.full(4, 1e-4)
    policy = session.policy.params
    mean, cov = state_action(m, s, policy, jittered, noise)
    lay = session.spec.layout
    mz, _ = augment(m, s, lay.angle_idx)
    _, szn = augment(m, s + np.diag(noise), lay.angle_idx)
    pi = controllers.moments(policy, mz[lay.feature_idx], szn[lay.feature_idx][:, lay.feature_idx])
    sat = saturation_moments(pi.mean, pi.cov + 1e-3 * np.eye(1), np.asarray(jittered.u_max))
    np.testing.assert_allclose(mean[-1:], sat.mean, rtol=1e-12)
    np.testing.assert_allclose(cov[-1:, -1:], sat.cov, rtol=1e-12)
    plain_mean, plain_cov = state_action(m, s, policy, session.spec, noise)
    np.testing.assert_array_equal(plain_mean[:-1], mean[:-1])
    assert plain_cov[-1, -1] < cov[-1, -1]
    j0 = float(expected_return(policy, post, m, s, session.spec))
    j1 = float(expected_return(policy, post, m, s, jittered))
    assert 0 < abs(j1 - j0) < 1e-2 * j0
    with pytest.raises(ValueError, match="policy_jitter must be a finite number >= 0"):
        scn.with_overrides({"learning.policy_jitter": -1e-6})


@pytest.mark.parametrize("optimizer, bounded", [("lbfgsb", True), ("lbfgsb_unbounded", False), ("minimize", False)])
def test_only_lbfgsb_holds_the_search_inside_its_bounds(optimizer, bounded):
    """A bowl whose lowest point lies outside the box: ``lbfgsb`` stops on the box's face, the
    unbounded optimisers reach the bottom."""
    centre = np.array([3.0, -0.5])
    fun = lambda x: (float(np.sum((x - centre) ** 2)), 2.0 * (x - centre))  # noqa: E731
    box = policy_search.Bounds(np.array([-1.0, -1.0]), np.array([1.0, 1.0]))
    x = []
    policy_search._run_optimizer(optimizer, lambda v: x.append(np.array(v)) or fun(v), np.zeros(2), fun(np.zeros(2))[0],
                                 box, 50, lambda v: None)
    best = min(x, key=lambda v: fun(v)[0])
    np.testing.assert_allclose(best, [1.0, -0.5] if bounded else centre, atol=1e-6)
    assert bounded == all(np.all(np.abs(v) <= 1.0 + 1e-12) for v in x)


def test_a_spent_wall_time_budget_ends_the_search_with_the_best_policy_so_far():
    rng = np.random.default_rng(3)
    scn, session, post = _cartpole_model(rng)
    args = (post, scn.initial_state.mu0, scn.initial_state.sigma0, session.spec)
    spent = optimise_policy(session.policy.params, *args, max_iter=15, max_seconds=1e-9)
    # the start is evaluated; the first evaluation the optimiser asks for finds the budget spent
    assert spent.evaluations == 1 and spent.iterations == 0 and "budget of 1e-09 s spent" in spent.message
    assert spent.predicted_cost == spent.initial_cost
    np.testing.assert_array_equal(controllers.flatten(spent.policy), controllers.flatten(session.policy.params))
    # a budget that is not reached changes nothing
    free = optimise_policy(session.policy.params, *args, max_iter=4)
    ample = optimise_policy(session.policy.params, *args, max_iter=4, max_seconds=1e6)
    assert ample.iterations == free.iterations == 4 and ample.predicted_cost == free.predicted_cost
    assert ample.predicted_cost < spent.predicted_cost


def test_a_search_that_stopped_improving_ends_at_the_flat_rule():
    rng = np.random.default_rng(3)
    scn, session, post = _cartpole_model(rng)
    args = (post, scn.initial_state.mu0, scn.initial_state.sigma0, session.spec)
    free = optimise_policy(session.policy.params, *args, max_iter=6)
    # every iteration that lowers J by less than 99.9 % of it is "flat": the search ends after 2
    flat = optimise_policy(session.policy.params, *args, max_iter=6, flat_iters=2, flat_fraction=0.999)
    assert flat.iterations == 2 and "flat" in flat.message and free.iterations == 6
    assert free.predicted_cost <= flat.predicted_cost < flat.initial_cost
    # a search that keeps improving is not stopped: with fraction 0 only no progress at all is flat
    strict = optimise_policy(session.policy.params, *args, max_iter=6, flat_iters=2, flat_fraction=0.0)
    assert strict.iterations == 6 and strict.predicted_cost == free.predicted_cost


def test_invalid_predictions_are_flagged_not_rewarded():
    from ros2_pilco.core.prediction.rollout import step_is_valid

    good = jnp.diag(jnp.array([1.0, 2.0]))
    indefinite = jnp.array([[1.0, 2.0], [2.0, 1.0]])
    assert bool(step_is_valid(good, jnp.asarray(0.3)))
    assert not bool(step_is_valid(indefinite, jnp.asarray(0.3)))
    assert not bool(step_is_valid(good, jnp.asarray(-0.5)))  # a "negative cost" is a numerical artefact
    assert not bool(step_is_valid(good.at[0, 0].set(jnp.nan), jnp.asarray(0.3)))


def test_slightly_indefinite_covariances_are_shifted_to_psd():
    from ros2_pilco.core.prediction.rollout import nearest_psd_shift

    a = np.array([[1.0, 0.0], [0.0, -1e-5]])
    b = nearest_psd_shift(a)
    assert np.linalg.eigvalsh(b)[0] >= -1e-15 and abs(b[0, 0] - (1.0 + 1e-5)) < 1e-15
    good = np.diag([2.0, 3.0])
    np.testing.assert_array_equal(nearest_psd_shift(good), good)


@pytest.mark.skipif(not os.path.exists("/proc/self/maps"), reason="Linux memory-map accounting")
def test_compiled_rollouts_are_released_when_memory_mappings_run_short():
    rng = np.random.default_rng(4)
    scn, session, post = _cartpole_model(rng)
    fg = policy_search.value_and_grad_fn(session.policy.params, session.spec)
    fg(jnp.asarray(controllers.flatten(session.policy.params)), session.policy.params, post,
       scn.initial_state.mu0, scn.initial_state.sigma0)  # compile: XLA maps its machine code
    used, limit = policy_search._memory_maps()
    assert not policy_search.release_compiled_if_crowded(fraction=1.0)  # plenty left: keep
    assert policy_search._value_and_grad_fn.cache_info().currsize >= 1
    assert policy_search.release_compiled_if_crowded(fraction=0.0)  # "crowded": drop them
    assert policy_search._value_and_grad_fn.cache_info().currsize == 0
    assert policy_search._memory_maps()[0] < used  # the mappings really went away


def test_padding_the_model_with_zero_weight_points_changes_nothing():
    from ros2_pilco.core.policy.search import padded

    rng = np.random.default_rng(5)
    scn, session, post = _cartpole_model(rng, n=37)
    big = padded(post, step=50)
    assert big.X.shape[0] == 50 and big.beta.shape[1] == 50 and big.iK.shape[1:] == (50, 50)
    assert padded(big, step=50) is big
    m0, s0 = scn.initial_state.mu0, scn.initial_state.sigma0
    spec = dataclasses.replace(session.spec, horizon=3)
    f = jax.jit(jax.value_and_grad(lambda p, model: expected_return(p, model, m0, s0, spec)))
    like = controllers.RBFParams(*map(jnp.asarray, session.policy.params))
    (j1, g1), (j2, g2) = (f(like, type(post)(*map(jnp.asarray, m))) for m in (post, big))
    np.testing.assert_allclose(float(j2), float(j1), rtol=1e-12)
    for a, b in zip(g1, g2):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-9, atol=1e-12)
