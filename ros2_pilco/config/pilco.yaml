# ros2_pilco node parameters (ROS 2 parameters file).
#
# Used by `ros2-pilco launch` (ros2_pilco/launcher.py) and by launch/ros2_pilco.launch.py.
# Every parameter can also be given on the command line: `--ros-args -p name:=value`, or
# changed at run time with `ros2 param set /pilco/<node> name value` unless marked read-only.
# ROS parameters are typed: write doubles with a decimal point (1.0, not 1).
#
# Lines starting with "#   name:" are parameters whose default comes from the scenario YAML
# (ros2_pilco/scenarios/<name>.yaml); uncomment one to override the scenario's value.
#
# Keep every value in a per-node section and do NOT add a "/**:" section: rcl applies the
# "/**" entry (where command-line `-p name:=value` overrides go) before the node's own
# section when the file defines "/**" first, which would make this file beat the command line.

/**/plant:
  ros__parameters:
    scenario: cartpole            # scenario name or YAML path; give all nodes the same one (read-only)
    mode: realtime                # realtime: one step every dt / real_time_factor s (zero-order hold);
                                  # lockstep: integrate as soon as the command for the current sample arrives
    real_time_factor: 1.0         # simulated seconds per wall second in realtime mode [0.01, 100]
    lockstep_max_rate: 0.0        # lockstep: at most this many steps per wall s (0.0: unlimited); e.g. 50.0
                                  # keeps the free-running plant from starving the learner between trials
    lockstep_recorder_topic: learner/recorded  # lockstep flow control: the learner's acknowledgements; the
                                  # plant never runs further than lockstep_max_lag ahead of them ("": off; read-only)
    lockstep_max_lag: 50          # samples the lockstep plant may run ahead of the newest recorded one [1, 900]
    lockstep_recorder_timeout: 5.0  # s to wait for a lagging recorder before stepping anyway (0: wait while it exists)
    command_timeout: 0.5          # s without a command -> zero force (watchdog, logged); 0 disables
    noise.schedule_clock: sim     # noise.schedule times count from plant start (sim) or from the last reset (reset)
    publish_ground_truth: true    # also publish the true state on ground_truth (simulation only)
    publish_clock: true           # publish the simulated time on /clock (read-only); the launchers start
                                  # every node with use_sim_time when they start this plant
    #   max_effort: [10.0]        # hard actuator limit per control, commands clamped to it (read-only; scenario
                                  # plant.max_effort; a value here may only tighten it)
    #   seed: 0                   # initial-state and noise generators (read-only; scenario seed)
    #   noise.kind: gaussian      # gaussian | skew_normal | student_t | salt_pepper (scenario noise.kind)
    #   noise.std: 0.01           # measurement-noise sigma before the first schedule step (scenario noise.std)
    #   noise.schedule: ""        # sigma steps "t1:s1,t2:s2" in s, e.g. "60.0:0.04" (scenario noise.schedule);
                                  # "s0,t1:s1" (leading sigma) also sets the initial sigma
    #   noise.alpha: 0.0          # skew_normal shape alpha, Eq. (6-5) (scenario noise.params.alpha)
    #   noise.dof: 5.0            # student_t degrees of freedom, Eq. (6-7) (scenario noise.params.nu)
    #   noise.location: 0.1       # salt_pepper location a >= sigma, Eq. (6-9) (scenario noise.params.a)

/**/controller:
  ros__parameters:
    scenario: cartpole            # scenario name or YAML path (read-only)
    mode: zero                    # zero | random (uniform in +-u_max, seeded) | policy (last valid policy)
    diagnostics_period: 1.0       # s between /diagnostics messages (mode, counters, decision latency)
    latency_log_period: 10.0      # s between decision-latency lines at debug level (also on /diagnostics); 0: never
    #   u_max: 10.0               # amplitude of random commands, at most max_effort (scenario controller.u_max)
    #   max_effort: [10.0]        # hard actuator limit per control: every command is clamped to it and a policy
                                  # whose u_max exceeds it is rejected (read-only; scenario plant.max_effort;
                                  # a value here may only tighten it)
    #   seed: 0                   # random-mode generator (read-only; scenario seed)

/**/monitor:
  ros__parameters:
    scenario: cartpole            # scenario name or YAML path (read-only)
    k: 1                          # states out of bounds needed when decision is k_of_n
    consecutive: 1                # samples in a row the rule must hold before it fires
    sigma_pi: 0.0                 # sigma_eps,pi of Eq. (7-4); 0.0: take it from the received model
    normalise_residuals: true     # divide residuals by sqrt(1 + sum_k (I+J)^2): the prediction input is a
                                  # measurement, not the true state (core/apilco/residuals.py)
    retrain.action: learner/relearn    # Relearn action whose goal is sent when the rule fires (relative name)
    retrain.learner_status: learner/status  # goals go out only while the learner reports 'operating'
    retrain.cooldown: 30.0        # minimum wall s between relearn goals
    retrain.variance_trial: false # ask the learner for a zero-input variance trial first (Eq. 7-5)
    diagnostics_period: 1.0       # s between /diagnostics messages
    #   window: 30                # N residuals per variance estimate (scenario apilco.window)
    #   confidence: 0.99          # two-sided chi-square interval (scenario apilco.confidence)
    #   weights: [1.0, 1.0, 0.0, 1.0]   # w of Eq. (7-5), normalised to sum 1 (scenario apilco.weights)
    #   excluded_states: [2]      # states left out of decision and sigma estimate (scenario apilco.excluded_states)
    #   decision: all             # all | any | k_of_n (scenario apilco.decision)
    #   retrain.enabled: false    # send a relearn goal when the rule fires (scenario apilco.enabled)
    #   retrain.settle_samples: 30   # samples the rule must keep holding before the call, so sigma_hat
                                     # measures the new noise only (scenario apilco.window)
    #   retrain.warm_start_trials: 2 # initial trials with the current policy (scenario apilco.warm_start_trials)

/**/learner:
  ros__parameters:
    scenario: cartpole            # scenario name or YAML path (read-only)
    data_dir: ~/.ros/ros2_pilco/data  # journal + trial/policy/model artefacts; same dir = resume (read-only)
    auto_start: true              # learn at start-up if nothing was learned yet; resume an unfinished session
    stop_when_solved: true        # end a session at the first solved policy trial; in a relearning session
                                  # the new policy must also beat the old one (see confirm_trials)
    plant_reset_service: plant/reset   # ros2_pilco_msgs/ResetEpisode service of the plant or the bridge (relative name)
    reset_timeout: 0.0            # s to wait for a new episode; 0.0: as long as the reset service is there (a
                                  # homing routine or an operator may take minutes; the status shows waiting_for_reset)
    controller_node: controller   # node whose 'mode' parameter is set per trial (relative name)
    service_timeout: 10.0         # s to wait for a service / parameter answer
    trial_timeout: 0.0            # wall s per trial; 0.0: 3 H dt + 30
    policy_ack_timeout: 5.0       # s to wait for the controller's diagnostics to show a new policy
    max_trial_retries: 3          # retries of a trial that could not be recorded (gap, foreign reset, timeout)
    journal_batch: 1              # samples per journal write + fsync; 1: each sample durable at once
    status_period: 1.0            # s between ~/status messages
    #   max_trials: 15            # policy trials per session (scenario learning.max_trials)
    #   initial_trials: 1         # trials before the first model (scenario learning.initial_random_trials)
    #   sigma_pi: 0.01            # sigma_eps,pi of the first session, Eq. (3-49) (scenario controller.noise_std)
    #   seed: 0                   # session generators (read-only; scenario seed)
    #   confirm_trials: 2         # relearning: repetitions a new policy must pass, each solved and the
                                  # mean cost <= the old policy's warm-start trials (scenario apilco.confirm_trials)
    #   variance_trial_duration: 50.0  # s of zero input in a variance trial (scenario apilco.variance_trial_duration)
    #   policy_search_seconds: 0.0  # wall-time budget per policy search, best policy so far kept; 0.0: none
                                    # (scenario learning.policy_search_seconds)

/**/bridge:
  ros__parameters:
    # The robot bridge, started in place of the plant for a real robot (docs/robot.md). Every
    # parameter but diagnostics_period is read-only: set them here or with -p at start-up.
    scenario: cartpole            # scenario name or YAML path; its plant section describes the robot (read-only)
    robot.state_topic: /joint_states   # the robot driver's sensor_msgs/JointState, any rate (joint_state_broadcaster)
    robot.command_topic: /effort_controller/commands  # forward command controller: Float64MultiArray of the
                                  # efforts of plant.actuated, in that order
    robot.stamp_source: header    # when a robot state was measured: header (the driver's stamp, same clock as
                                  # this node; unstamped messages by receipt) | receipt (when it arrived)
    command_timeout: 0.5          # s without effort_command before the bridge stops commanding; 0.0: never
    stop_action: zero             # stop commanding = zero (zero effort every dt) | hold (send nothing: the robot's
                                  # controller keeps its last command); on stale state, command timeout, reset
    diagnostics_period: 1.0       # s between /diagnostics messages (counters, reset state, added latency)
    #   stale_timeout: 0.2        # s: an older robot state is stale: no sample, stop commanding (2 dt, >= 0.1)
    #   max_effort: [10.0]        # hard actuator limit per control, commands clamped to it (scenario
                                  # plant.max_effort; a value here may only tighten it)
    #   reset.mode: operator      # routine | operator (scenario plant.reset.mode)
    #   reset.service: /robot/home   # routine: the robot's std_srvs/Trigger homing service (scenario plant.reset.service)
    #   reset.settle_time: 1.0    # routine: s the state must stay within settle_tolerance (scenario)
    #   reset.settle_tolerance: [0.01, 0.05]  # routine: largest change per state over settle_time, -1.0: not
                                  # checked (scenario plant.reset.settle_tolerance)
    #   reset.timeout: 60.0       # s for homing + settling, or for the operator's confirmation; 0.0: no limit (scenario)
