# Outcome of one sub-goal step of a task (k-step success), checked by the simulator or a person.
std_msgs/Header header
uint32 subgoal_index             # which task step this is (0-based)
string label                     # e.g. grasp, place
uint32 step                      # episode step at which it was decided
bool success
string failure_reason            # empty on success
