# A-PILCO variance tracker telemetry, one per measured sample, on /pilco/monitor/status.
std_msgs/Header header
string[] state_names
uint64 samples                 # residuals entered into the tracker so far
uint64 rejected                # malformed / non-finite samples rejected
bool model_ready               # a GP model has been received
bool ready                     # window full: decisions are valid (first N samples excluded)
uint32 window                  # N
float64 confidence             # e.g. 0.99
float64 sigma_pi               # sigma_eps,pi in the chi-square denominator (Eq. 7-4)
float64[] prediction           # one-step GP mean prediction y_hat (Eqs. 7-1, 7-2)
float64[] residual             # y - y_hat (Eq. 7-3)
float64[] variance             # windowed residual variance per state
float64[] chi2                 # (N-1) var / sigma_pi^2 per state (Eq. 7-4)
float64 chi2_lower
float64 chi2_upper
bool[] out_of_bounds
bool[] decision_states         # states used by the decision rule
float64 sigma_hat              # tracked sigma, sqrt(w . var) (Eq. 7-5)
bool triggered                 # decision rule fired on this sample
uint32 consecutive             # consecutive samples the rule has held
float64 update_time_ms         # monitor compute time for this sample
