# Second-order system G(s) = 1 / (s^2 + s + 1) driven to the set-point x = 1
# (thesis section 4-2-1, Eqs. 4-2..4-6; results in section 4-3, Figure 4-2).
name: second_order
description: >-
  Learn to steer the linear second-order system x_ddot = -x - x_dot + u (Eq. 4-3) from
  rest to the steady state x = 1, x_dot = 0 (Eq. 4-6) within a 4 s trial.
seed: 0

plant:
  name: second_order
  model: second_order         # simulated by ros2_pilco.core.sim.plants.SecondOrderSystem
  state_names: [x, x_dot]     # Eq. (4-3); no angles, so the GP inputs are [x, x_dot, u] (Eq. 4-5)
  angle_idx: []
  control_dim: 1
  joints:
    - {name: mass_slider, position: x, velocity: x_dot}
  actuated: [mass_slider]
  max_effort: [10.0]          # hard actuator limit, the control range of section 4-3
  reset: {mode: simulated}    # x0 ~ N(mu0, Sigma0), Eq. (4-4)
  params: {}                  # none: G(s) = 1 / (s^2 + s + 1) is fixed (omega_n = 1, zeta = 0.5)

dt: 0.1                       # s; 10 Hz control (section 4-1)
trial_duration: 4.0           # s, i.e. H = 40 steps (section 4-3: "the trial length is four seconds")

initial_state:                # Eq. (4-4): N(0, 0.1^2 I)
  mean: [0.0, 0.0]
  std: [0.1, 0.1]

cost:                         # Eq. (3-70) with T^-1 = diag(weights) / width^2
  type: target
  width: 0.25                 # sigma_c = 1/4 (section 4-2)
  target: [1.0, 0.0]          # Eq. (4-6)
  weights: [1.0, 1.0]         # Euclidean distance over both states (Eq. 3-68)

controller:
  type: rbf                   # section 4-3 compares rbf and gp with five basis functions
  num_basis: 5
  u_max: 10.0                 # control range [-10, 10] (section 4-3)
  noise_std: 0.01             # sigma_eps,pi, used when type is gp
  init_weight_std: 0.1        # Eq. (4-1)
  lengthscale_original: 1.0   # section 4-1
  lengthscale_augmented: 0.7  # unused here (no angles)

noise:                        # not specified in section 4-2-1; same small noise as the cart-pole
  kind: gaussian
  std: 0.01
  params: {}
  schedule: []

learning:
  initial_random_trials: 1    # "one initial trial is made with a random input" (section 4-3)
  max_trials: 10
  stop_when_solved: false
  gp_train_iters: 200
  gp_restarts: 1
  policy_iters: 50
  max_pseudo_inputs: 300
  pseudo_input_iters: 0
  policy_restarts: 1
  restart_above: 0.95
  stall_trials: 3
  stall_tolerance: 0.05
  stall_explore_above: 0.5

success:                      # over the last second: x within 0.1 of 1, x_dot within 0.2 of 0
  window: 1.0
  target: [1.0, 0.0]
  tolerance: [0.1, 0.2]

apilco:                       # settings used if enabled; w of Eq. (7-5) over both states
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
