"""sim_node: a gymnasium environment (MuJoCo first) stepped at a fixed rate or in lockstep."""
