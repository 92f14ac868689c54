# Cart-pole swing-up with an RBF network of ten basis functions (Eqs. 3-42..3-46) instead of
# the default GP controller with 100. Everything not
# given here is the cartpole scenario's (dt 0.1 s, H = 40, one random trial, u_max 10 N,
# cost width 0.25, x0 ~ N(0, 0.1^2 I), sigma 0.01).
extends: cartpole
name: cartpole_rbf
description: >-
  Swing up and balance the cart-pole with a ten-basis-function RBF controller, learned
  with PILCO from one random trial.

controller:
  type: rbf
  num_basis: 10

learning:
  # With the toolbox's 150 iterations the early searches of RBF-10 use all of them and are
  # still descending (predicted costs 36 -> 31 over five trials); 600 let them converge.
  policy_iters: 600
  # A stall (three policy trials not lowering the best cost by 5 %) searches from three fresh
  # controllers, 150 iterations each, and runs the rest of the 600 from the one predicting least:
  # one fresh search per stall finds one basin, and a stalled seed can stay at 25-38 for 15 trials.
  stall_fresh_starts: 3
  stall_screen_iters: 150
