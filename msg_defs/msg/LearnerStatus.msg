# Learner progress on /pilco/learner/status.
std_msgs/Header header
uint32 session
uint32 trial
string phase                  # idle | starting | random_trial | warm_start_trial | policy_trial | confirm_trial | variance_trial | waiting_for_reset | training_model | optimising_policy | operating | error
uint64 data_points
float64[] trial_costs         # total cost of every trial of this session so far
float64 last_model_seconds
float64 last_policy_seconds
float64 sigma_pi
bool solved                   # a new policy of this session solved the task (in a relearning session: also in its
                              # confirmation trials, at no more than the old policy's mean warm-start cost)
string message
uint32 policy_trials          # policy trials of this session so far ...
uint32 max_trials             # ... of at most this many
uint32 search_iteration       # the running policy search's iteration ...
uint32 search_max_iterations  # ... of at most this many (0: no search running)
float64 best_predicted_cost   # its lowest predicted cost so far (NaN: none)
float64 eta_seconds           # estimated seconds left of the session (NaN: not known yet)
