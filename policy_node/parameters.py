"""policy_node's parameters: one dataclass, declared and checked by ddpg_ros.ros.parameters.

Live ones apply between two answers: a new `checkpoint` is loaded first and the running
actor kept if it fails; a new exploration is built before it replaces the old one. An actor
on `actor_topic` is taken between two answers too (policy_node.actor_messages).
"""

from __future__ import annotations

from dataclasses import dataclass

from ddpg_ros.ddpg.config import NOISE_KINDS
from ddpg_ros.parameter_spec import NodeParameterSet, at_least, one_of, parameter, positive


@dataclass(frozen=True)
class PolicyParameters(NodeParameterSet):
    checkpoint: str = parameter("", "path of the actor checkpoint (actor.safetensors); required unless "
                                "actor_topic is set", live=True)
    actor_topic: str = parameter("", "take actors from ddpg_ros_msgs/Policy messages on this topic (trainer "
                                 "--publish-actor TOPIC), each checked as a reload is; without a checkpoint "
                                 "nothing is answered until the first valid one comes; '' = off")
    interface: str = parameter("", "interface file (YAML): standard topics in, a ros2_control/Twist command "
                               "out; '' = ddpg_ros_msgs Observation/Action")
    managed: bool = parameter(False, "a lifecycle node: configure loads checkpoint and interface, activate "
                              "starts answering (ros2 lifecycle set); false: both at start, no lifecycle services")
    safe_command: str = parameter("zero", "with an interface: the one command sent on deactivate, zero | hold",
                                  live=True, check=one_of("zero", "hold"))
    exploration: str = parameter("none", "none | gaussian | ou | param (data collection)", live=True,
                                 check=one_of(*NOISE_KINDS))
    exploration_sigma: float = parameter(0.1, "noise scale in [-1,1] action units; for param, the target "
                                         "distance", live=True, check=at_least(0.0))
    ou_theta: float = parameter(0.15, "mean reversion of OU noise", live=True, check=at_least(0.0))
    seed: int = parameter(0, "seed of the exploration noise")
    max_observation_age: float = parameter(0.5, "seconds; older observations are not answered (0 = answer all)",
                                           live=True, check=at_least(0.0))
    watch_checkpoint: bool = parameter(True, "reload the checkpoint when its file changes")
    watch_period: float = parameter(0.5, "seconds between checks of the checkpoint file", check=positive)
    diagnostics_period: float = parameter(1.0, "seconds between /diagnostics messages", check=positive)
    stats_file: str = parameter("", "write the final statistics as JSON here at exit")
    stale_after: float = parameter(1.0, "seconds without an observation after which the input is reported "
                                   "stale on /diagnostics (WARN)", live=True, check=positive)
    lean_wait: bool = parameter(True, "wait for observations on a lean wait set (false: executor spin)")
    gc_in_slack: bool = parameter(True, "garbage-collect only in slack time")
    housekeeping_period: float = parameter(0.1, "seconds between executor spins in slack time", check=positive)
