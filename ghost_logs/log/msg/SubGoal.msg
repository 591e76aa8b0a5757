# One sub-goal of an episode: the end-effector keypoints at the step where a sub-goal ends.
std_msgs/Header header
uint32 index                     # 0-based order within the episode
string label                     # e.g. grasp, place, final
uint32 step                      # step index at which the sub-goal is reached
string source                    # gripper (extracted at gripper transitions) | annotation
string[] names                   # keypoint names, as in EndEffectorKeypoints
geometry_msgs/Point[] keypoints  # 4 points in world, metres
