# First-order system x_dot = -x + u (thesis Eq. 2-28, the GP example of section 2-3 and
# Figure 3-2), turned into a control task: reach and hold x = 1. The thesis uses this system
# only for identification, so the learning settings here are our own small choices.
name: first_order
description: >-
  Steer the first-order lag G(s) = 1 / (1 + s) (Eq. 2-28) from x = 0 to x = 1 and hold it
  (steady-state input u = 1) within a 4 s trial; a fast smoke test of the whole loop.
seed: 0

plant:
  name: first_order
  model: first_order          # simulated by ros2_pilco.core.sim.plants.FirstOrderSystem
  state_names: [x]            # GP inputs [x, u], targets [delta x] (Eq. 3-4)
  angle_idx: []
  control_dim: 1
  joints:
    - {name: x, position: x, velocity: null}   # a position-only joint: JointState without velocity
  actuated: [x]
  max_effort: [10.0]          # hard actuator limit
  reset: {mode: simulated}    # x0 ~ N(mu0, Sigma0), Eq. (3-3)
  params: {}                  # none: time constant 1 s and gain 1 are fixed by Eq. (2-28)

dt: 0.1                       # s; 10 Hz control
horizon: 40                   # 4 s; about four time constants

initial_state:                # x0 ~ N(0, 0.1^2), as in section 2-3-1
  mean: [0.0]
  std: [0.1]

cost:
  type: target
  width: 0.25                 # sigma_c = 1/4 (section 4-2)
  target: [1.0]
  weights: [1.0]

controller:
  # An affine policy u = A x + b suffices here (u = 1 holds x = 1), which keeps this
  # scenario fast; use rbf or gp to exercise the nonlinear controllers.
  type: linear
  num_basis: 1                # unused by the linear controller
  u_max: 10.0                 # same control range as the second-order system
  noise_std: 0.01
  init_weight_std: 0.1
  lengthscale_original: 1.0
  lengthscale_augmented: 0.7

noise:                        # section 2-3 uses N(0, 0.1); a control task needs less
  kind: gaussian
  std: 0.01
  params: {}
  schedule: []

learning:
  initial_random_trials: 1
  max_trials: 5
  stop_when_solved: true      # stop as soon as the criterion below holds
  gp_train_iters: 100
  gp_restarts: 1
  policy_iters: 30
  max_pseudo_inputs: 300
  pseudo_input_iters: 0
  policy_restarts: 1
  restart_above: 0.95
  stall_trials: 3
  stall_tolerance: 0.05
  stall_explore_above: 0.5

success:                      # x within 0.1 of 1 over the last second
  window: 1.0
  target: [1.0]
  tolerance: [0.1]

apilco:
  enabled: false
  window: 30
  confidence: 0.99
  weights: [1.0]
  excluded_states: []
  decision: all
  variance_trial_duration: 50.0
  warm_start_trials: 1
  confirm_trials: 2
  false_alarm_tolerance: 0.2
