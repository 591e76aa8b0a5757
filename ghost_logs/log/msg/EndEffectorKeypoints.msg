# Four end-effector keypoints of one step, in header.frame_id (always "world"), metres.
# Robot (aloha): names = [gripper_base, left_fingertip, right_fingertip, grasp_center]
# Human hand:    names = [palm, thumb_tip, index_tip, grasp_center]
# The keypoints message is written last in each step: a step is complete when it is present.
std_msgs/Header header
string embodiment
string source                    # fk | tracker | annotation
string[] names                   # 4 names, order as above
geometry_msgs/Point[] points     # 4 points
float32[] confidence             # 4 values in [0, 1]; 1 for forward kinematics
float64 gripper_opening_m        # distance between the two fingertips (robot) or thumb-index (human)
bool gripper_closed              # open/closed state of the gripper or hand
