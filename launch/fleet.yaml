# A fleet: N control loops (sim_node + policy_node in /robot1 .. /robotN, each its own seed), one
# recorder of every loop into one bag, and one learner (trainer bags --watch) whose actors every
# policy_node takes from /ddpg_ros/actor (ddpg_ros_msgs/Policy). For the pip launcher:
#   launcher launch/fleet.yaml --robots 4 --set sim_node.env_id=HalfCheetah-v5 --set sim_node.rate_hz=100
# ros2 launch ddpg_ros fleet.launch.py robots:=4 env_id:=HalfCheetah-v5 runs this file too.
# Parameters are those of `sim_node --ros-args` / `policy_node --ros-args`, options those of
# `trainer bags`; see launch/README.md. Signed: the trainer signs each actor with
# fleet/keys/learner.key (made at launch where it does not exist, with learner.pub beside it) and
# every policy_node takes only actors that key signed, newer than the last it took (kept in
# fleet/robot<k>/actor_state.json across runs; the trainer's versions go on above the newest the
# key signed, counted in fleet/keys/learner.versions.json, so a second run's actors are newer).
# Each launch writes its bag and trainer run in a folder of its own, fleet/$(run)/ ($(run): its
# start, 2026_12_24-10_45_01): a second run never meets the first's.
robots: 2                       # --robots N; robot k's seeds are seed + k
robot_nodes:
  - executable: sim_node
    parameters:
      env_id: Pendulum-v1
      mode: realtime            # realtime | lockstep
      rate_hz: 0.0              # 0 = 1/env.dt
      fallback: hold            # hold | zero
      seed: 0
      wait_for_recorder: true   # every loop is in the bag from its first message
      publish_joint_states: false
  - executable: policy_node
    parameters:
      checkpoint: ""            # none: it answers from the first actor the trainer publishes
      actor_topic: /ddpg_ros/actor
      trusted_keys: [fleet/keys/learner.pub]   # the learner's public key
      actor_state: fleet/$(robot)/actor_state.json   # the newest version taken, robot by robot, across runs
      exploration: gaussian     # none | gaussian | ou | param
      exploration_sigma: 0.2
      seed: 0
nodes:
  - executable: recorder
    parameters:
      output: fleet/$(run)/bag  # $(run): the launch's start, 2026_12_24-10_45_01, a folder per run
      namespaces: $(robot_namespaces)
processes:
  - executable: trainer
    arguments: [bags]
    options:
      watch: $(recorder.output)
      env: $(sim_node.env_id)
      out: fleet/$(run)/trainer
      publish_actor: $(policy_node.actor_topic)
      signing_key: fleet/keys/learner.key      # made at launch where it does not exist
      seed: 0
      updates: 1000000
      export_every: 250
      eval_every: 2000          # noise-free evaluations, the learning curve (5 episodes: 0.03 s Pendulum, 0.25 s HalfCheetah)
      no_progress: true
      stop_status: 0            # stopped by the launch (Ctrl-C, another process's end), outputs saved: a clean finish
