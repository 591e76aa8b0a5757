# A high-level policy's goal prediction at one step (rollouts): a GMM over 4 keypoints.
std_msgs/Header header
string policy
uint32 step
uint32 subgoal_index             # the sub-goal the prediction is for
float32[] weights                # K top mixing weights, descending
geometry_msgs/Point[] means      # K x 4 points, component-major, world, metres
geometry_msgs/Point[] sampled    # 4 points: the goal handed to the low-level policy
geometry_msgs/Point[] target     # 4 points: the true sub-goal when known, else empty
float32 sigma_m                  # isotropic standard deviation of each component
float32 nll                      # negative log-likelihood of target under the GMM (NaN if unknown)
