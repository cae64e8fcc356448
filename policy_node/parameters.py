"""policy_node's parameters: one dataclass, declared and checked by ddpg_ros.ros.parameters.

Live ones apply between two answers: a new `checkpoint` is loaded first and the running
actor kept if it fails; a new exploration is built before it replaces the old one. An actor
on `actor_topic` is taken between two answers too (policy_node.actor_messages).
"""

from __future__ import annotations

from dataclasses import dataclass

from ddpg_ros.ddpg.config import NOISE_KINDS
from ddpg_ros.ddpg.limits import MAX_POLICY_BYTES
from ddpg_ros.parameter_spec import (LONGEST_WAIT_S, STRING_ARRAY, NodeParameterSet, above, at_least, one_of,
                                     parameter, positive, user_file_path, user_path_text)

# In [-1, 1] action units: with a sigma of 10 an action is clipped to a bound 92 % of the time (a
# random bang-bang policy), and a huge one overflows OU's state to inf and then NaN.
MAX_EXPLORATION_SIGMA = 10.0
# OU's state is x (1 - theta) + noise each answer: beyond theta 2 it grows |1 - theta|-fold each
# time and is inf (then NaN) within about 1000 answers at theta 3.
MAX_OU_THETA = 2.0


@dataclass(frozen=True)
class PolicyParameters(NodeParameterSet):
    checkpoint: str = parameter("", "path of the actor checkpoint (actor.safetensors); required unless "
                                "actor_topic is set", live=True, check=user_path_text)
    actor_topic: str = parameter("", "take actors from ddpg_ros_msgs/Policy messages on this topic (trainer "
                                 "--publish-actor TOPIC), each checked as a reload is; without a checkpoint "
                                 "nothing is answered until the first valid one comes; '' = off")
    trusted_keys: list[str] | None = parameter(STRING_ARRAY, "public keys (NAME.pub of `trainer keys`) whose "
                                               "signed actors actor_topic takes; unsigned, other keys' and badly "
                                               "signed ones are refused; unset: actors from anyone on the domain")
    actor_state: str = parameter("", "with trusted_keys: JSON file that keeps the newest version taken from each "
                                 "key across restarts (an older or equal one is refused); '' = in memory only")
    max_actor_bytes: int = parameter(MAX_POLICY_BYTES, "a Policy message with more data bytes is refused before "
                                     "it is hashed or copied (a 256-256 actor is about 270 kB)", check=positive)
    interface: str = parameter("", "interface file (YAML): standard topics in, a ros2_control/Twist command "
                               "out; '' = ddpg_ros_msgs Observation/Action", check=user_file_path)
    managed: bool = parameter(False, "a lifecycle node: configure loads checkpoint and interface, activate "
                              "starts answering (ros2 lifecycle set); false: both at start, no lifecycle services")
    safe_command: str = parameter("zero", "with an interface: the one command sent on deactivate, zero | hold",
                                  live=True, check=one_of("zero", "hold"))
    exploration: str = parameter("none", "none | gaussian | ou | param (data collection)", live=True,
                                 check=one_of(*NOISE_KINDS))
    exploration_sigma: float = parameter(0.1, "noise scale in [-1,1] action units; for param, the target "
                                         "distance", live=True, check=at_least(0.0, MAX_EXPLORATION_SIGMA))
    ou_theta: float = parameter(0.15, "mean reversion of OU noise", live=True, check=at_least(0.0, MAX_OU_THETA))
    seed: int = parameter(0, "seed of the exploration noise",
                          check=at_least(0))  # numpy refuses a negative seed
    max_observation_age: float = parameter(0.5, "seconds; older observations are not answered (0 = answer all)",
                                           live=True, check=at_least(0.0))
    watch_checkpoint: bool = parameter(True, "reload the checkpoint when its file changes")
    watch_period: float = parameter(0.5, "seconds between checks of the checkpoint file",
                                    check=above(0.0, LONGEST_WAIT_S))
    diagnostics_period: float = parameter(1.0, "seconds between /diagnostics messages",
                                          check=above(0.0, LONGEST_WAIT_S))
    stats_file: str = parameter("", "write the final statistics as JSON here at exit", check=user_path_text)
    stale_after: float = parameter(1.0, "seconds without an observation after which the input is reported "
                                   "stale on /diagnostics (WARN)", live=True, check=positive)
    lean_wait: bool = parameter(True, "wait for observations on a lean wait set (false: executor spin)")
    gc_in_slack: bool = parameter(True, "garbage-collect only in slack time")
    housekeeping_period: float = parameter(0.1, "seconds between executor spins in slack time",
                                           check=above(0.0, LONGEST_WAIT_S))
