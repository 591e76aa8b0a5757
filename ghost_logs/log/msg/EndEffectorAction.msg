# Absolute end-effector command of the active arm, 10-D: position (3), 6D rotation (6), gripper (1).
# rotation_6d holds the first two columns of R_world_ee, column by column:
#   [R00, R10, R20, R01, R11, R21]  (Zhou et al. 2019)
std_msgs/Header header
float64[3] position_m
float64[6] rotation_6d
float64 gripper_opening_m
