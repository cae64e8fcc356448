"""The actor policy_node answers with, replaced only whole (no rclpy; tests drive it in-process).

`ActorKeeper` holds the actor in use and the parameters in force. It loads the checkpoint at
configure; a reload (the file changed, or ~/reload), a live change of checkpoint or
exploration, or an actor that comes on actor_topic (policy_node.actor_messages) builds the new
actor whole before it replaces the running one, which stays when anything fails. With
actor_topic and no checkpoint there is no actor until the first valid one comes.
policy_node.responder answers with whatever actor is in use here.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ddpg_ros.ddpg.checkpoint import CheckpointError
from ddpg_ros.ddpg.policy import Policy
from ddpg_ros.errors import ConfigError
from ddpg_ros.interface.file import Interface
from policy_node.actor_messages import ActorMessages
from policy_node.actor_trust import ActorTrust, trust_from_parameters
from policy_node.exploration import Exploration
from policy_node.parameters import PolicyParameters
from policy_node.reloader import Reloader


@dataclass(frozen=True)
class Actor:
    """The actor that answers: the checkpoint file's reloader (None without a checkpoint), its
    Policy, the exploration around it (seeded `seed + version`), its version and where it came
    from in words (the file, or actor_topic and the message's version)."""

    reloader: Reloader | None
    policy: Policy
    exploration: Exploration
    version: int
    source: str

    @property
    def takes_last_action(self) -> bool:
        return self.policy.meta.input_dim > self.policy.meta.obs_dim


def _noise(params: PolicyParameters) -> tuple[str, float, float]:
    return params.exploration, params.exploration_sigma, params.ou_theta


def _say_whose_actors(params: PolicyParameters, trust: ActorTrust, logger) -> None:
    """One line at start: whose actors actor_topic takes (a warning where it is anyone's, or where
    trusted_keys checks none)."""
    if params.actor_topic and trust.signed_only:
        logger.info(f"actor_topic {params.actor_topic}: taking actors {trust.described()}")
    elif params.actor_topic:
        logger.warning(f"actor_topic {params.actor_topic} without trusted_keys: actors are taken from anyone on "
                       f"the domain (trainer keys makes a key pair; docs/fleet.md, signed actors)")
    elif trust.signed_only:
        logger.warning("trusted_keys is set but actor_topic is not: no actor comes to be checked")


class ActorKeeper:
    """`params` are the parameters in force (a live change replaces them whole once the actor it
    asks for is built; the responder reads its limits there too); `logger` has info/warning/error
    (the node's, or a logging.Logger)."""

    def __init__(self, params: PolicyParameters, logger):
        self.params, self.logger = params, logger
        self.actor: Actor | None = None  # while configured (and, with actor_topic, once one came)
        self.delivered = ActorMessages(params.actor_topic, logger.warning,
                                       trust_from_parameters(params.trusted_keys, params.actor_state),
                                       params.max_actor_bytes)
        _say_whose_actors(params, self.delivered.trust, logger)
        self.policy_version = 0  # of the last actor used; a new one is the next

    def load(self) -> Actor | None:
        """The parameters' checkpoint with its exploration, as the next version, not yet in use;
        None without a checkpoint when actors come on actor_topic (ConfigError, CheckpointError)."""
        if not self.params.checkpoint:
            if self.params.actor_topic:
                return None
            raise ConfigError("parameter 'checkpoint' is required (-p checkpoint:=/path/actor.safetensors), "
                              "unless actors come on a topic (-p actor_topic:=TOPIC)")
        reloader = Reloader(Path(self.params.checkpoint).expanduser(), self.logger.warning)
        policy = reloader.load()
        try:
            return self._actor(reloader, policy, self.policy_version + 1, self.params)
        except ValueError as exc:
            raise ConfigError(str(exc)) from exc

    def use(self, actor: Actor | None) -> None:
        """Answer with `actor` from the next observation on (None: unconfigured)."""
        self.actor = actor
        if actor is not None:
            self.policy_version = actor.version

    def _actor(self, reloader: Reloader | None, policy: Policy, version: int, params: PolicyParameters,
               source: str | None = None) -> Actor:
        """`policy` (from `source`, else the reloader's file) with a new exploration of `params`
        (ValueError for a bad noise)."""
        kind, sigma, ou_theta = _noise(params)
        exploration = Exploration(kind, sigma, policy, seed=params.seed + version, ou_theta=ou_theta)
        return Actor(reloader, policy, exploration, version, source or str(reloader.path))

    def reload(self) -> tuple[bool, str]:
        """The actor's file loaded again (a change noticed, or ~/reload): whether it is in use, in words."""
        actor = self.actor
        if actor is None or actor.reloader is None:
            return False, ("no checkpoint file: actors come on " + self.delivered.topic if self.delivered.topic
                           else "not configured: the checkpoint is loaded at configure")
        try:
            policy = actor.reloader.load(current=actor.policy)
        except CheckpointError as exc:
            text = f"reload failed, keeping policy version {actor.version}: {exc}"
            self.logger.error(text)
            return False, text
        self.use(self._actor(actor.reloader, policy, actor.version + 1, self.params))
        text = (f"policy version {self.policy_version} from {actor.reloader.path} "
                f"(trained {policy.meta.step} steps, loaded in {actor.reloader.last_load_ms:.1f} ms)")
        self.logger.info(text)
        return True, text

    def poll_checkpoint(self) -> None:
        if self.actor is not None and self.actor.reloader is not None and self.actor.reloader.changed():
            self.reload()

    def take(self, msg, interface: Interface | None = None) -> bool:
        """An actor that came on actor_topic (a ddpg_ros_msgs/Policy), in use from the next answer
        once checked (policy_node.actor_messages), with the message's version; refused in one
        logged line, the running actor kept, otherwise. Whether it is in use."""
        actor, delivered = self.actor, self.delivered
        try:
            policy, signer = delivered.check(msg, actor.policy if actor else None, interface)
            new = self._actor(actor.reloader if actor else None, policy, msg.version, self.params,
                              delivered.source(msg))
            delivered.took(policy, signer, msg.version)
        # Anything a message makes fail is a refusal: the actor writer's transient-local history
        # hands the same message to every restart, so one that ended the node would end it again.
        except Exception as exc:
            keeping = f"keeping policy version {actor.version}" if actor else "still no actor: answering nothing"
            self.logger.error(f"actor refused, {keeping}: {delivered.refuse(msg, exc)}")
            return False
        self.use(new)
        signed = f", signed by key {signer}" if signer else ""
        self.logger.info(f"policy version {new.version} from {delivered.topic} (env {policy.meta.env_id}{signed}, "
                         f"trained {policy.meta.step} steps, checked and loaded in {delivered.last_load_ms:.1f} ms)")
        return True

    def change(self, params: PolicyParameters) -> str | None:
        """A live parameter change that passed its checks: the reason it is refused, or None once
        it is in use. Unconfigured, the values are kept for the next `load`."""
        actor = self.actor
        if actor is not None:
            new = self._changed_actor(actor, params)
            if isinstance(new, str):
                return new
            if new.policy is not actor.policy:
                self.logger.info(f"policy version {new.version} from {new.source}")
            self.use(new)
        self.params = params
        return None

    def _changed_actor(self, actor: Actor, params: PolicyParameters) -> Actor | str:
        """The actor for `params`: a new checkpoint loaded and a new exploration built before
        anything changes, or the reason either failed."""
        reloader, policy = actor.reloader, actor.policy
        if params.checkpoint != self.params.checkpoint:
            if not params.checkpoint:
                return "checkpoint must name an actor file"
            reloader = Reloader(Path(params.checkpoint).expanduser(), self.logger.warning)
            try:
                policy = reloader.load(current=actor.policy)
            except CheckpointError as exc:
                return f"checkpoint not loaded, keeping {actor.source}: {exc}"
        if policy is actor.policy and _noise(params) == _noise(self.params):
            return actor
        try:
            return self._actor(reloader, policy, actor.version + (policy is not actor.policy), params,
                               actor.source if policy is actor.policy else None)
        except ValueError as exc:
            return str(exc)

    def statistics(self) -> dict:
        """The actor's part of /diagnostics and the stats file: what is in use, its reloads and deliveries."""
        actor = self.actor
        reloader = actor.reloader if actor else None
        return {
            "env_id": actor.policy.meta.env_id if actor else "",
            "checkpoint": str(reloader.path) if reloader else self.params.checkpoint,
            "policy_version": self.policy_version,
            "reloads": max(0, reloader.loads - 1) if reloader else 0,
            "reload_failures": reloader.failures if reloader else 0,
            "last_reload_error": reloader.last_error if reloader else "",
            "exploration": self.params.exploration,
            "inference_backend": actor.exploration.backend if actor else "",
            **self.delivered.statistics(),
        }
