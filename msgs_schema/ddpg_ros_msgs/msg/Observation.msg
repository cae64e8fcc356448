# One observation of the simulator, published at a fixed rate (realtime) or on each answer (lockstep).
# header.stamp: when the observation was taken: simulated time (the /clock sim_node publishes,
# from 0) with sim_node's publish_clock; otherwise the node's clock: wall time, or /clock under
# use_sim_time. header.frame_id: the env, a gymnasium id (Pendulum-v1) or a task file's absolute path.
std_msgs/Header header
# Episode counter since the node started, and step within it (0 right after reset).
uint32 episode
uint32 step
float32[] observation
# Reward of the transition that led here; 0 after reset.
float32 reward
# MDP termination (no bootstrapping) and time-limit truncation (bootstrapping) are kept apart.
bool terminated
bool truncated
# True when no valid answer to the previous observation arrived in time (a deadline miss) and
# the sim applied its fallback (hold or zero) to get here. An answer that came late was not
# the action applied, so no transition is made from the previous observation.
bool fallback_action
