"""policy_node's parameters: one list, declared and checked by ddpg_ros.ros.parameters.

Live ones apply between two answers: a new `checkpoint` is loaded first and the running
actor kept if it fails; a new exploration is built before it replaces the old one. An actor
on `actor_topic` is taken between two answers too (policy_node.actor_messages).
"""

from ddpg_ros.ddpg.config import NOISE_KINDS
from ddpg_ros.ros.parameters import ParameterSpec, at_least, one_of, parameters_class, positive

PARAMETERS = (
    ParameterSpec("checkpoint", "", "path of the actor checkpoint (actor.safetensors); required unless "
                  "actor_topic is set", live=True),
    ParameterSpec("actor_topic", "", "take actors from ddpg_ros_msgs/Policy messages on this topic (trainer "
                  "--publish-actor TOPIC), each checked as a reload is; without a checkpoint nothing is answered "
                  "until the first valid one comes; '' = off"),
    ParameterSpec("interface", "", "interface file (YAML): standard topics in, a ros2_control/Twist command out; "
                  "'' = ddpg_ros_msgs Observation/Action"),
    ParameterSpec("managed", False, "a lifecycle node: configure loads checkpoint and interface, activate starts "
                  "answering (ros2 lifecycle set); false: both at start, no lifecycle services"),
    ParameterSpec("safe_command", "zero", "with an interface: the one command sent on deactivate, zero | hold",
                  live=True, check=one_of("zero", "hold")),
    ParameterSpec("exploration", "none", "none | gaussian | ou | param (data collection)", live=True,
                  check=one_of(*NOISE_KINDS)),
    ParameterSpec("exploration_sigma", 0.1, "noise scale in [-1,1] action units; for param, the target distance",
                  live=True, check=at_least(0.0)),
    ParameterSpec("ou_theta", 0.15, "mean reversion of OU noise", live=True, check=at_least(0.0)),
    ParameterSpec("seed", 0, "seed of the exploration noise"),
    ParameterSpec("max_observation_age", 0.5, "seconds; older observations are not answered (0 = answer all)",
                  live=True, check=at_least(0.0)),
    ParameterSpec("watch_checkpoint", True, "reload the checkpoint when its file changes"),
    ParameterSpec("watch_period", 0.5, "seconds between checks of the checkpoint file", check=positive),
    ParameterSpec("diagnostics_period", 1.0, "seconds between /diagnostics messages", check=positive),
    ParameterSpec("stats_file", "", "write the final statistics as JSON here at exit"),
    ParameterSpec("stale_after", 1.0, "seconds without an observation after which the input is reported stale "
                  "on /diagnostics (WARN)", live=True, check=positive),
    ParameterSpec("lean_wait", True, "wait for observations on a lean wait set (false: executor spin)"),
    ParameterSpec("gc_in_slack", True, "garbage-collect only in slack time"),
    ParameterSpec("housekeeping_period", 0.1, "seconds between executor spins in slack time", check=positive),
)

PolicyParameters = parameters_class("PolicyParameters", PARAMETERS)
