"""A fleet in a launch description: many robots' loops, one recorder, one learner (no rclpy needed).

    robots: 2                         # launcher --robots N, ros2 launch ... robots:=N
    robot_nodes:                      # once per robot k = 1..N, in <namespace>/robot<k>
      - executable: sim_node
        parameters: {env_id: Pendulum-v1, seed: 0}   # a `seed` is seed + k: each robot its own
    nodes:                            # once: the fleet's own
      - executable: recorder
        parameters: {namespaces: $(robot_namespaces)}   # ['/robot1', '/robot2']
    processes:
      - executable: trainer
        options: {env: $(sim_node.env_id)}               # another entry's value, after --set

A value that is exactly `$(robot_namespaces)` or `$(NAME.KEY)` is replaced, `$(robot)` in a
robot node's text value is its namespace without the leading '/' (`fleet/$(robot)/state.json`:
fleet/robot1/state.json), for what each robot keeps apart, and `$(run)` in any text value is this
launch's start time, 2026_12_24-10_45_01 (rosbag2's default bag name), for what each run keeps
apart (`fleet/$(run)/bag`: every launch records, learns and keeps its robots' actor state anew). A robot's nodes stop together when one
of them exits (the other robots go on); the fleet's own stop everything.

Signed actors: a `trainer` process whose `signing_key` names a key that does not exist yet gets a
new pair made there before anything starts (make_missing_signing_keys, as `trainer keys` makes
it: NAME.key and NAME.pub beside it), which the robots' policy_nodes name in `trusted_keys`.
`launcher launch/fleet.yaml` and `ros2 launch ddpg_ros fleet.launch.py` both run launch/fleet.yaml
through `fleet_specs`, so the two start the same processes.
"""

from __future__ import annotations

import copy
import re
import time

from pathlib import Path

from ddpg_ros.ros.launch_description import Description, LaunchError, NodeSpec, apply_overrides
from ddpg_ros.signing import KeyFileError, generate_keys, load_signing_key

ROBOT_NAMESPACES = "$(robot_namespaces)"
ROBOT = "$(robot)"
RUN = "$(run)"
REFERENCE = re.compile(r"\$\((\w+)\.(\w+)\)")

# fleet.launch.py's arguments beside robots, trainer, namespace and params_file: what each sets in
# the description (its default is the description's value there) and its help text.
LAUNCH_ARGUMENTS = {
    "env_id": (["sim_node.env_id"], "gymnasium id or task file of every robot (the trainer's --env follows it)"),
    "mode": (["sim_node.mode"], "realtime | lockstep"),
    "rate_hz": (["sim_node.rate_hz"], "loop rate in realtime mode; 0 = 1/env.dt"),
    "fallback": (["sim_node.fallback"], "hold | zero"),
    "seed": (["sim_node.seed", "policy_node.seed", "trainer.seed"], "robot k's nodes take seed + k, as the demo's"),
    "exploration": (["policy_node.exploration"], "none | gaussian | ou | param"),
    "exploration_sigma": (["policy_node.exploration_sigma"], "exploration noise scale"),
    "actor_topic": (["policy_node.actor_topic", "trainer.publish_actor"],
                    "the learner's actors (ddpg_ros_msgs/Policy)"),
    "signing_key": (["trainer.signing_key"], "the learner's private key, NAME.key, which signs its actors (made "
                                             "at launch, with NAME.pub, where it does not exist)"),
    "trusted_keys": (["policy_node.trusted_keys"], "the public keys whose actors the robots take: the learner's "
                                                   "NAME.pub (copied to a robots-only host)"),
    "bag": (["recorder.output"], "the fleet's bag, every robot's loop in it (the trainer watches it)"),
    "trainer_out": (["trainer.out"], "the trainer's output folder (checkpoint, actor, learning curve)"),
    "updates": (["trainer.updates"], "gradient updates before the trainer, and the fleet, stop"),
    "eval_every": (["trainer.eval_every"], "updates between the learner's noise-free evaluations (its learning "
                                           "curve); false: none"),
}


def robot_count(value) -> int:
    """The number of robots from YAML (2) or a command line ('2'): an integer >= 1."""
    text = str(value).strip()
    if isinstance(value, bool) or not text.isdigit() or int(text) < 1:
        raise LaunchError(f"robots must be an integer >= 1, got {value!r}")
    return int(text)


def robot_namespace(parent: str, k: int) -> str:
    return f"{parent.rstrip('/')}/robot{k}"


def _robot_copy(template: NodeSpec, namespace: str, k: int) -> NodeSpec:
    spec = copy.deepcopy(template)
    spec.namespace, spec.group = namespace, namespace
    spec.parameters = {key: _replaced(value, ROBOT, namespace.lstrip("/")) for key, value in spec.parameters.items()}
    if "seed" in spec.parameters:
        seed = spec.parameters["seed"]
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise LaunchError(f"{spec.name}.seed must be an integer, got {seed!r}")
        spec.parameters["seed"] = seed + k
    return spec


def _replaced(value, name: str, text: str):
    """`value` with `name` replaced by `text` in it, or in each text of a list; any other as it is."""
    if isinstance(value, str):
        return value.replace(name, text)
    if isinstance(value, list):
        return [_replaced(v, name, text) for v in value]
    return value


def run_name() -> str:
    """`$(run)`: the launch's start, local time to the second, as rosbag2 names a bag it is not
    given a name for (rosbag2_2026_12_24-10_45_01)."""
    return time.strftime("%Y_%m_%d-%H_%M_%S")


def _substitute(specs: list[NodeSpec], values: dict[str, dict], namespaces: list[str]) -> None:
    """Replace each value that is `$(robot_namespaces)` or `$(NAME.KEY)` (one level: the value it
    names is taken as it is after --set)."""
    for spec in specs:
        table = spec.options if spec.process else spec.parameters
        for key, value in table.items():
            if value == ROBOT_NAMESPACES:
                table[key] = list(namespaces)
            elif isinstance(value, str) and (match := REFERENCE.fullmatch(value)):
                name, other = match.groups()
                if other not in values.get(name, {}):
                    raise LaunchError(f"{spec.name}.{key}: {value} names no value of the description")
                table[key] = values[name][other]


def expand(description: Description, overrides: list[str], namespace: str | None = None,
           robots=None, run: str | None = None) -> list[NodeSpec]:
    """Every node and process to start: the fleet's nodes, each robot's, then the processes, with
    --set `overrides` (one robot node's name sets it for every robot) and --namespace applied;
    `run` is `$(run)` (default: run_name(), now)."""
    if robots is not None and not description.robot_nodes:
        raise LaunchError("--robots: this description has no robot_nodes")
    count = robot_count(robots if robots is not None else description.robots or 1)
    for template in description.robot_nodes:
        if template.namespace:
            raise LaunchError(f"robot_nodes: {template.name} has a namespace; robot k's is <namespace>/robot<k>, "
                              f"the fleet's namespace is --namespace's")
    apply_overrides(description.templates, overrides, namespace)
    values = {s.name: copy.deepcopy(s.options if s.process else s.parameters) for s in description.templates}
    parent = namespace or ""
    namespaces = [robot_namespace(parent, k) for k in range(1, count + 1)] if description.robot_nodes else []
    robot_specs = [_robot_copy(t, namespaces[k - 1], k) for k in range(1, count + 1) for t in description.robot_nodes]
    specs = [*copy.deepcopy(description.nodes), *robot_specs, *copy.deepcopy(description.processes)]
    _substitute(specs, values, namespaces)
    run = run or run_name()
    for spec in specs:
        table = spec.options if spec.process else spec.parameters
        table.update({key: _replaced(value, RUN, run) for key, value in table.items()})
    return specs


def launch_arguments(description: Description) -> dict[str, tuple[str, str]]:
    """fleet.launch.py's arguments: name -> (default, help), defaults from the description."""
    values = {s.name: s.options if s.process else s.parameters for s in description.templates}
    table = {"robots": (str(description.robots or 1), "loops in the fleet: /robot1 .. /robotN (an integer >= 1)")}
    for name, (targets, text) in LAUNCH_ARGUMENTS.items():
        node, _, key = targets[0].partition(".")
        table[name] = (str(values.get(node, {}).get(key, "")), text)
    table["trainer"] = ("true", "false: the robots only; the recorder and the learner run on another host")
    table["namespace"] = ("", "parent namespace of the fleet: robots in <namespace>/robot<k>")
    return table


def fleet_specs(description: Description, arguments: dict[str, str], run: str | None = None) -> list[NodeSpec]:
    """What `ros2 launch ddpg_ros fleet.launch.py` starts for its (string) arguments: the same as
    `launcher` with the --set each argument stands for (`run`: expand's)."""
    overrides = [f"{target}={arguments[name]}" for name, (targets, _) in LAUNCH_ARGUMENTS.items()
                 if name in arguments for target in targets]
    with_learner = arguments.get("trainer", "true").lower()
    if with_learner not in ("true", "false"):
        raise LaunchError(f"trainer must be true or false, got {arguments['trainer']!r}")
    if with_learner == "false":
        _refuse_the_learners_arguments(description, arguments)
    specs = expand(description, overrides, arguments.get("namespace") or None, arguments.get("robots"), run)
    return specs if with_learner == "true" else robots_only(specs)


# The arguments that set only the recorder or the trainer, which trainer:=false does not start.
LEARNER_ARGUMENTS = ("bag", "trainer_out", "updates", "eval_every", "signing_key")


def _refuse_the_learners_arguments(description: Description, arguments: dict[str, str]) -> None:
    """trainer:=false with an argument of the learner's given (not its default): a LaunchError.
    Before, `bag:=f3/bag trainer:=false` ran the robots and nothing said the bag was not made."""
    defaults = launch_arguments(description)
    given = [f"{name}:={arguments[name]}" for name in LEARNER_ARGUMENTS
             if name in arguments and arguments[name] != defaults[name][0]]
    if given:
        raise LaunchError(f"{', '.join(given)} set the recorder or the trainer, and trainer:=false starts neither "
                          f"(they run on the learner's host): leave {'them' if len(given) > 1 else 'it'} out, "
                          f"or launch with trainer:=true")


def robots_only(specs: list[NodeSpec]) -> list[NodeSpec]:
    """Without the fleet's own nodes and processes (recorder, trainer): the robots of a host whose
    learner runs on another."""
    return [s for s in specs if s.group]


def make_missing_signing_keys(specs: list[NodeSpec]) -> list[str]:
    """A new key pair for each `trainer` process whose `signing_key` option names a NAME.key that
    does not exist (NAME.pub beside it, never overwritten); what was made, in words. Called by the
    launchers before they start anything, so the policy_nodes find the NAME.pub they trust."""
    made = []
    for spec in specs:
        key = spec.options.get("signing_key") if spec.process and spec.executable == "trainer" else None
        if not key or Path(str(key)).exists():
            continue
        path = Path(str(key))
        if path.suffix != ".key":
            raise LaunchError(f"{spec.name}.signing_key {str(key)!r}: name a NAME.key file (made with NAME.pub "
                              f"beside it where it does not exist)")
        try:
            key_path, pub_path = generate_keys(path.parent, path.stem)
        except (KeyFileError, OSError) as exc:
            raise LaunchError(f"{spec.name}.signing_key: cannot make a key pair: {exc}") from None
        made.append(f"made the key pair {key_path} and {pub_path} (key id {load_signing_key(key_path).key_id}): "
                    f"{spec.name} signs its actors with it, the policy_nodes that trust {pub_path} take them")
    return made
