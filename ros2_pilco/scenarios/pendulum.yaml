# Swing-up of a torque-limited pendulum about a fixed pivot. Not a thesis scenario: the
# settings follow the pendulum benchmark of the PILCO literature (Deisenroth, 2010) and are
# our own choices, documented here. Plant (ros2_pilco.core.sim.plants.Pendulum): point mass m at
# distance l, m l^2 theta_ddot = u - b theta_dot - m g l sin theta.
# Angle measured anti-clockwise from hanging down; upright is theta = pi (+ 2 k pi).
name: pendulum
description: >-
  Swing up a torque-limited pendulum from hanging down and balance it upright within a
  4 s trial.
seed: 0

plant:
  name: pendulum
  model: pendulum             # simulated by ros2_pilco.core.sim.plants.Pendulum
  # State convention (fixed by the model): [theta_dot, theta] (angle index 1); GP inputs
  # [theta_dot, sin theta, cos theta, u] (the Eq. 4-11 / A-2 pattern), targets Delta of both.
  state_names: [theta_dot, theta]
  angle_idx: [1]
  control_dim: 1              # torque at the pivot, N m
  joints:
    - {name: pendulum_hinge, position: theta, velocity: theta_dot}
  actuated: [pendulum_hinge]
  max_effort: [5.0]           # N m; hard actuator limit (controller.u_max must not exceed it)
  reset: {mode: simulated}    # x0 ~ N(mu0, Sigma0), Eq. (3-3)
  params:                     # names as in ros2_pilco.core.sim.plants
    m: 1.0                    # kg
    l: 1.0                    # m
    b: 0.01                   # viscous friction, N m s/rad
    g: 9.82                   # m/s^2

dt: 0.1                       # s; 10 Hz control
horizon: 40                   # 4 s: a bang-bang energy pump with u_max = 5 reaches the top
                              # after about 2.4 s, leaving time to catch and balance

initial_state:                # hanging down, nearly at rest
  mean: [0.0, 0.0]
  std: [0.1, 0.1]

cost:
  # Pole-tip distance to the upright tip, d^2 = l^2 [sin^2 theta + (cos theta + 1)^2]
  # (Eq. 3-69 with x = 0), written as a target cost on z = [theta_dot, theta, sin, cos]
  # (appendix A-1) so it is wrap-free: target sin = 0, cos = -1, weights l^2 = 1.
  # width 0.5 m: sigma_c = 1/4 of chapter 4 scaled from the 0.5 m cart-pole pole to l = 1 m.
  type: target
  augment_angles: true
  width: 0.5
  target: [null, null, 0.0, -1.0]
  weights: [0.0, 0.0, 1.0, 1.0]

controller:
  type: gp                    # the thesis' controller of choice (section 4-4)
  num_basis: 10
  # N m. Gravity torque peaks at m g l = 9.82 N m, so the motor cannot lift the pendulum
  # directly and must pump energy (the PILCO benchmark's ratio u_max / (max gravity torque)
  # of about 1/2). With u_max = 2.5 a simple pump needs > 4.5 s for this point mass.
  u_max: 5.0
  noise_std: 0.01             # sigma_eps,pi = sigma_eps
  init_weight_std: 0.1        # Eq. (4-1)
  lengthscale_original: 1.0   # section 4-1
  lengthscale_augmented: 0.7  # sin/cos of theta

noise:
  kind: gaussian
  std: 0.01
  params: {}
  schedule: []

learning:
  initial_random_trials: 1
  max_trials: 15
  stop_when_solved: false
  gp_train_iters: 300
  gp_restarts: 2
  policy_iters: 100
  max_pseudo_inputs: 300
  pseudo_input_iters: 0
  policy_restarts: 1
  restart_above: 0.95
  stall_trials: 3
  stall_tolerance: 0.05
  stall_explore_above: 0.5

success:                      # over the last second: within 0.2 rad of upright (mod 2 pi)
  window: 1.0
  target: [null, pi]
  tolerance: [null, 0.2]

apilco:                       # chapter 7 settings transferred; both states observed
  enabled: false
  window: 30
  confidence: 0.99
  weights: [1.0, 1.0]
  excluded_states: []
  decision: all
  variance_trial_duration: 50.0
  warm_start_trials: 1
  confirm_trials: 2
  false_alarm_tolerance: 0.2
