# The answer to one Observation.
# header.stamp: the stamp of the observation answered (the latency key).
std_msgs/Header header
# (episode, step) of the observation answered.
uint32 episode
uint32 step
float32[] action
# Increases by one each time policy_node loads a new actor.
uint32 policy_version
# True when exploration noise was added to the actor's output.
bool exploratory
