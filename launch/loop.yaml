# The control loop for the pip launcher (no ros2launch needed):
#   launcher launch/loop.yaml --set policy_node.checkpoint=runs/demo/actor.safetensors
#   launcher launch/loop.yaml --namespace /robot1 --set sim_node.env_id=Hopper-v5 ...
# Parameters are those of `sim_node --ros-args` / `policy_node --ros-args`; see README.
nodes:
  - executable: policy_node
    parameters:
      checkpoint: ""            # required: set it with --set policy_node.checkpoint=PATH
      exploration: none         # none | gaussian | ou | param
      exploration_sigma: 0.1
      max_observation_age: 0.5
  - executable: sim_node
    parameters:
      env_id: Pendulum-v1       # sim_node's own defaults, as loop.launch.py's
      mode: realtime            # realtime | lockstep
      rate_hz: 0.0              # 0 = 1/env.dt (Pendulum-v1: 20 Hz, its real time)
      fallback: hold            # hold | zero
      action_timeout: 0.1       # lockstep only
      max_episode_steps: 0      # 0 = the env's own time limit
      publish_joint_states: true
      publish_clock: false
      max_steps: 0              # 0 = run until stopped
