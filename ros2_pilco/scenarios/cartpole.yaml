# Cart-pole swing-up and balancing (thesis section 4-2-2; also chapters 6 and 7).
# Units: SI (m, s, rad, N). Angles are measured anti-clockwise from hanging down,
# so the upright target is theta = pi (+ 2 k pi).
name: cartpole
description: >-
  Swing up the pendulum of a cart-pole and balance it with the cart in the centre of the
  track (Eqs. 4-7..4-12), learned with PILCO from one random trial.
seed: 0                       # master seed; every sampler gets a Generator derived from it

plant:
  name: cartpole
  model: cartpole             # simulated by ros2_pilco.core.sim.plants.CartPole (Eqs. 4-7, 4-8);
                              # null: an external plant (a robot behind the bridge, docs/robot.md)
  # State convention (fixed by the model): [x, x_dot, theta_dot, theta] (Eq. 4-10, angle index 3).
  state_names: [x, x_dot, theta_dot, theta]
  angle_idx: [3]              # GP inputs use sin/cos of theta (Eq. 4-11, appendix A-1)
  control_dim: 1              # horizontal force on the cart, N
  joints:                     # sensor_msgs/JointState on joint_states: each joint's position and velocity state
    - {name: cart_slider, position: x, velocity: x_dot}
    - {name: pole_hinge, position: theta, velocity: theta_dot}
  actuated: [cart_slider]     # the joint each control drives (its effort entry)
  max_effort: [10.0]          # N; hard actuator limit: every command is clamped to it, and a policy
                              # whose saturation u_max exceeds it is rejected (read-only in the nodes)
  reset:
    mode: simulated           # the plant node draws x0 ~ N(mu0, Sigma0) (Eq. 3-3); robots: routine | operator
  params:                     # Eqs. (4-7), (4-8); names as in ros2_pilco.core.sim.plants
    m1: 0.5                   # cart mass, kg
    m2: 0.5                   # pole mass, kg
    l: 0.5                    # pole length, m
    b: 0.1                    # cart-rail friction, N/(m/s)
    g: 9.82                   # gravity, m/s^2

dt: 0.1                       # s; 10 Hz control (section 4-1)
# H = 40 steps = 4 s per trial. The thesis uses 2.5 s trials in chapter 4 and 4 s trials in
# chapters 6-7 (robustness and A-PILCO); 4 s gives the policy time to balance after the
# swing-up, which the success criterion below checks over the last second.
horizon: 40

initial_state:                # x0 ~ N(mu0, Sigma0), Eq. (3-3): hanging down, at rest
  mean: [0.0, 0.0, 0.0, 0.0]
  std: [0.1, 0.1, 0.1, 0.1]   # Sigma0 = 0.1^2 I (shorthand for a diagonal cov)

cost:                         # saturating cost on the pole-tip distance, Eqs. (3-69)-(3-71)
  type: cartpole
  width: 0.25                 # sigma_c = 1/4 (section 4-2)
  pole_length: 0.5            # l in Eq. (3-71), m

controller:
  # GP controller (section 4-1): chosen in section 4-4 for the rest of the thesis, and its
  # sigma_eps,pi is the reference variance of the A-PILCO chi^2 test (Eq. 7-4).
  # 100 basis functions. The PILCO toolbox's cart-pole set-up (scenarios/cartPole/settings_cp.m)
  # and the thesis use ten: that is the cartpole_toolbox scenario. With ten and 150 search
  # iterations the 4 s swing-up often settles at a partial swing (trial costs ~27-35); with 100
  # it swings up within a few trials (docs/design.md, "Scenarios"). RBF-10 with 600 iterations
  # is the cartpole_rbf scenario. `ros2-pilco experiment controller-choice` reruns section 4-3.
  type: gp
  num_basis: 100
  u_max: 10.0                 # |u| <= 10 N via the saturation (section 3-3-2)
  noise_std: 0.01             # sigma_eps,pi = sigma_eps (section 4-1)
  init_weight_std: 0.1        # w, y_pi ~ N(0, 0.1^2), Eq. (4-1)
  lengthscale_original: 1.0   # initial length-scales of original state dims (section 4-1)
  lengthscale_augmented: 0.7  # ... and of the sin/cos dims (section 4-1)

noise:                        # measurement noise y_t = x_t + eps_t (Eq. 3-2, chapter 6)
  kind: gaussian              # gaussian | skew_normal | student_t | salt_pepper
  std: 0.01                   # iid N(0, 0.01^2) per state
  params: {}                  # skew_normal: {alpha}, student_t: {nu}, salt_pepper: {a}
  schedule: []                # optional [t, std] steps, e.g. [[10.0, 0.02]] (Figure 7-2)

learning:                     # Algorithm 3.1
  initial_random_trials: 1    # trials with u ~ U(-u_max, u_max) before the first model
  max_trials: 15              # learning iterations, each ending with one trial
  stop_when_solved: false     # keep learning after the success criterion first holds
  gp_train_iters: 300         # evidence-maximisation iterations per GP restart
  gp_restarts: 2              # extra random restarts of the GP hyper-parameters
  policy_iters: 150           # policy-optimisation iterations per learning iteration (toolbox: 150)
  policy_optimizer: lbfgsb    # L-BFGS-B, log length-scales bounded to [0.01, 100]; lbfgsb_unbounded:
                              # the same without bounds; minimize: the PILCO toolbox's BFGS
                              # (policy_iters line searches, unbounded)
  policy_search_seconds: 0.0  # wall-time budget per policy search, the best policy so far kept
                              # (0.0: none); bounds how long an online plant waits for the learner
  policy_flat_iters: 0        # > 0: a search ends once its predicted cost fell by at most
  policy_flat_fraction: 0.001 # this fraction of itself over that many iterations (0: run policy_iters)
  policy_pad_points: 100      # the search pads its model to a multiple of this many points (zero
                              # weight, no effect on J): one compiled rollout per multiple
  policy_input_noise: model   # measurement noise on the controller's input in the rollout: model
                              # (the GP's sn^2/2, as the PILCO toolbox 0.9), sigma_pi (sigma_eps,pi^2
                              # on every state: controller.noise_std, or sigma_hat after a variance
                              # trial) or none (as the toolbox's later propagated.m)
  policy_jitter: 0.0          # added to the controller's action variance in the rollout (the
                              # toolbox's gp2.m adds 1e-6)
  max_pseudo_inputs: 300      # switch to the sparse GP above this many points (section 3-5-3)
  pseudo_input_iters: 0       # FITC: 0 = pseudo-inputs are a random subset of the data;
                              # > 0 = that many likelihood iterations moving them (slow)
  policy_restarts: 1          # fresh controllers (Eq. 4-1) tried when the optimised one predicts
  restart_above: 0.95         # a cost above this fraction of the maximum H: the saturating cost is
                              # flat far from the target, and a search starting there stays there
  stall_trials: 3             # ... and when this many policy trials in a row, none solved, did not
  stall_tolerance: 0.05       # lower the best earlier one by 5 %: a search continued from a controller
                              # stuck in a local optimum (swinging without balancing) stays there
  stall_explore_above: 0.5    # ... and if that stall costs more than this fraction of H, the next trial
                              # runs the fresh controller's result even when it predicts more: the
                              # model of a stuck session knows only where its controller goes (1: never),
                              # unless the fresh result predicts more than restart_above of H
  stall_fresh_starts: 1       # fresh controllers searched on a stall; with more than one, each runs
  stall_screen_iters: 150     # this many iterations and the one predicting least runs the rest
                              # of policy_iters, all within one policy_search_seconds (cartpole_rbf: 3 of 150)

success:                      # "solved": over the last second of a trial ...
  window: 1.0                 # s
  target:    [0.0, null, null, pi]   # ... cart at the centre, pole upright (mod 2 pi)
  tolerance: [0.2, null, null, 0.2]  # ... within 0.2 m and 0.2 rad; null = not checked

apilco:                       # chapter 7
  enabled: false              # true: track the noise variance and relearn on a change
  window: 30                  # N samples per variance estimate (section 7-1)
  confidence: 0.99            # two-sided chi^2 confidence interval (Eq. 7-4, Table A-1)
  weights: [1.0, 1.0, 0.0, 1.0]  # w of Eq. (7-5), normalised to [1/3, 1/3, 0, 1/3]
  excluded_states: [2]        # theta_dot: biased residuals (Figure 7-2a), not used
  decision: all               # relearn when all non-excluded states exceed their bounds (thesis);
                              # or any, or k_of_n with k: 2
  consecutive: 1              # ... on this many samples in a row (M > 1 limits false triggers)
  variance_trial_duration: 50.0  # s of zero input to re-estimate the variance (section 7-1)
  warm_start_trials: 2        # initial trials run with the old controller (section 7-3): more varied
                              # data, steadier relearning (Fig. 7-7), and the old policy measured
                              # twice under the new noise for relearn_success (one lucky trial,
                              # 7.2 against its mean of 15.8, once kept the old policy: docs/results.md)
  confirm_trials: 2           # a relearned policy that beats the old one repeats its trial up to
                              # this many times, and must keep beating it, before it counts
  false_alarm_tolerance: 0.2  # a variance trial finding sigma within 20 % of the policy's sigma_pi
                              # means the chi^2 rule fired on model error: no relearning
  keep_data: true             # the relearning model also learns from the earlier sessions' trials
                              # (at the old noise), not from the new trials alone: offline at 0.04,
                              # seeds 1-5, relearned policies 9.84 vs 13.94 on average, none of 20
                              # failing (3 of 20 without); handed over 9.77 vs 9.96 (docs/results.md)
  relearn_fresh_starts: 2     # the first relearning search also runs from this many fresh controllers
                              # and keeps the lowest prediction: a search from the old policy stays
                              # in its local optimum (on one flagship run's relearning model: 17.0
                              # over 60 trials from the old policy, 11.0 from the fresh winner)
