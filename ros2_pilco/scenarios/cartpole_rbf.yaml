# Cart-pole swing-up with the classic PILCO set-up of issue 3: an RBF network of ten basis
# functions (Eqs. 3-42..3-46) instead of the default GP controller with 100. Everything not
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
  # With the toolbox's 150 iterations the early searches of RBF-10 used all of them and were
  # still descending (predicted costs 36 -> 31 over five trials, seed 2; solved in 1 of 5
  # seeds within 15 trials). With 600, 4 of 5 seeds solved within 15 trials before the rollout fix
  # of session 11, and 3 of 5 in session 15's round of all five (README, "Measured").
  policy_iters: 600
  # A stall (three policy trials not lowering the best cost by 5 %) searches from three fresh
  # controllers, 150 iterations each, and runs the rest of the 600 from the one predicting least:
  # with one fresh search per stall, seeds 2 and 5 of session 15 stalled at 25-38 for 15 trials.
  # With three, session 17 solved 4 of 5 seeds (1-4 at policy trials 10, 8, 6, 11; README).
  stall_fresh_starts: 3
  stall_screen_iters: 150
