# A learned PILCO policy, published transient-local on /pilco/policy so late joiners get it.
std_msgs/Header header
uint32 format_version        # ros2_pilco policy format (see ros2_pilco/core/persistence.py)
uint32 session               # learning session that produced it (increments on every retrain)
uint32 trial                 # trial index after which it was optimised
string controller_type       # linear | rbf | gp
uint32 state_dim             # D of the measured state the controller receives
uint32 action_dim            # F
float64[] u_max              # saturation limits per action dimension [F]
uint32[] angle_indices       # state indices replaced by sin/cos before the controller
float64 sigma_pi             # sigma_eps,pi the controller was learned with (Eq. 3-49)
ros2_pilco_msgs/NamedArray[] arrays   # controller parameters
