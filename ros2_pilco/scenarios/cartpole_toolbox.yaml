# The PILCO toolbox's cart-pole set-up (UCL-SML/pilco-matlab, scenarios/cartPole/settings_cp.m):
# a GP controller with ten basis functions (congp, nc = 10), dt 0.1 s, H = 40 (T = 4 s), one
# random trial (J = 1), 15 policy trials (N = 15), 150 policy-search iterations (opt.length),
# sigma 0.01 on every state, x0 ~ N(0, 0.1^2 I), u_max 10 N, cost width 0.25, controller
# length-scales 1 / 0.7 and sigma_eps,pi 0.01 (policy.p.hyp), and the toolbox's optimiser:
# minimize.m's BFGS (no opt.method is set, so fewer than 1000 parameters get BFGS) with
# Wolfe-Powell line searches of at most 30 evaluations (opt.MFEPLS), unbounded, 150 line
# searches; no restarts or stall rules. Everything else is the cartpole scenario's.
extends: cartpole
name: cartpole_toolbox
description: >-
  Swing up and balance the cart-pole with the PILCO toolbox's set-up: a GP controller of ten
  basis functions, learned from one random trial.

controller:
  num_basis: 10

learning:
  policy_optimizer: minimize  # the toolbox's BFGS (ros2_pilco/core/policy/minimize.py)
  policy_jitter: 1.0e-6       # gp2.m's jitter on the controller's action variance
  policy_restarts: 0          # the toolbox neither restarts a search ...
  stall_trials: 0             # ... nor handles a stall
