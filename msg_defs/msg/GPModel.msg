# The learned GP dynamics model as needed for one-step mean predictions (Eq. 7-1).
# Published transient-local on /pilco/model.
std_msgs/Header header
uint32 format_version
uint32 session
uint32 trial
uint32 state_dim                  # D
uint32 action_dim                 # F
uint32[] angle_indices            # state indices fed to the GP as sin/cos (Eq. 4-11)
float64 sigma_pi                  # noise sigma the monitor expects with this model: sigma_eps,pi of the controller in use, or, after a false alarm, the residual level measured with it
ros2_pilco_msgs/NamedArray[] arrays   # inputs X [n, Din], beta [E, n], log_ell [E, Din], log_sf [E], log_sn [E]
