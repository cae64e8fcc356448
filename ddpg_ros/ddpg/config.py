"""Hyper-parameters of DDPG and the two presets users pick from.

"paper" is Lillicrap et al. (2015), section 7: 400-300 units, batch normalisation,
action joined at the critic's second layer, lr 1e-4 / 1e-3, critic L2 1e-2,
tau 1e-3, batch 64. "modern" is what CleanRL and Stable-Baselines3 use today.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from ddpg_ros.ddpg.limits import MAX_HIDDEN_LAYERS, MAX_HIDDEN_WIDTH
from ddpg_ros.errors import ConfigError

NOISE_KINDS = ("ou", "gaussian", "param", "none")
ALGORITHMS = ("ddpg", "td3")
PRECISIONS = ("fp32", "bf16")


@dataclass(frozen=True)
class NetworkConfig:
    hidden: tuple[int, ...] = (256, 256)
    # Batch norm on the state input and the hidden layers (the paper's choice).
    batch_norm: bool = False
    # Layer norm on the actor's hidden layers: what parameter-space noise needs
    # so that one sigma perturbs every layer alike (Plappert et al. 2017).
    actor_layer_norm: bool = False
    # Index of the critic's hidden layer that receives the action: 0 joins it at the
    # input (modern), 1 at the second layer (the paper).
    critic_action_layer: int = 0
    # Final layers uniform in +-final_init (the paper's 3e-3); None: fan-in uniform like
    # every other layer (torch's default, which CleanRL and Stable-Baselines3 keep).
    final_init: float | None = None
    # States standardised by fixed statistics (ObservationScale, set from the dataset by
    # `trainer bags --normalize-observations`, as TD3+BC does); part of the saved networks, so
    # policy_node, `trainer eval` and the ONNX export apply them too.
    normalize_observations: bool = False


@dataclass(frozen=True)
class DDPGConfig:
    preset: str = "modern"
    network: NetworkConfig = field(default_factory=NetworkConfig)
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    critic_weight_decay: float = 0.0
    gamma: float = 0.99
    tau: float = 0.005
    batch_size: int = 256
    buffer_size: int = 1_000_000
    # Uniform random actions before the first update (0 = the paper: noise from step 0).
    learning_starts: int = 1000
    noise: str = "gaussian"
    noise_sigma: float = 0.1
    ou_theta: float = 0.15
    # Parameter noise: the action-space distance the perturbation should cause.
    param_noise_delta: float = 0.2
    param_noise_adapt_every: int = 50
    # "td3" (Fujimoto et al. 2018): twin critics (the smaller target Q), target policy smoothing
    # (noise policy_noise clipped at noise_clip) and the actor and targets every policy_delay updates.
    algo: str = "ddpg"
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    policy_delay: int = 2
    # TD3+BC (Fujimoto & Gu 2021): actor loss -lambda Q(s, pi(s)) + (pi(s) - a)^2 with
    # lambda = bc_alpha / mean|Q| (detached); 0 = plain. For learning from one policy's data.
    bc_alpha: float = 0.0
    # The actor and critic see the observation followed by the last action sent, normalised
    # (zero at an episode's start): with an actuation delay the command still in effect is part
    # of the state, which the observation alone does not show. Every consumer of the actor
    # composes it: envs.LastActionInObservation in-process, policy_node in the loop.
    last_action_in_observation: bool = False
    # The update's arithmetic: "bf16" runs its forward passes under torch.autocast (the matmuls in
    # bfloat16, the weights, gradients and Adam state in float32). Fast only where the hardware
    # multiplies bf16 (AMX, AVX-512 BF16, a GPU); on this project's AVX2 CPU 75x slower than fp32
    # (docs/benchmarks.md, "The learner against this CPU's matmul peak").
    precision: str = "fp32"

    def replace(self, **changes) -> "DDPGConfig":
        if "network" in changes and isinstance(changes["network"], dict):
            changes["network"] = dataclasses.replace(self.network, **changes["network"])
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data) -> "DDPGConfig":
        """The config `to_dict` gave (a checkpoint's); ConfigError for anything but a dict of its
        fields, each of its type (integers for floats too), with any field left out at its default."""
        values = _typed_fields(cls, data, "config")
        network = _typed_fields(NetworkConfig, values.pop("network", {}), "config.network")
        return cls(network=NetworkConfig(**network), **values)


PRESETS: dict[str, DDPGConfig] = {
    "paper": DDPGConfig(
        preset="paper",
        network=NetworkConfig(hidden=(400, 300), batch_norm=True, critic_action_layer=1, final_init=3e-3),
        actor_lr=1e-4,
        critic_lr=1e-3,
        critic_weight_decay=1e-2,
        gamma=0.99,
        tau=1e-3,
        batch_size=64,
        learning_starts=0,
        noise="ou",
        noise_sigma=0.2,
    ),
    "modern": DDPGConfig(),
}


def make_config(preset: str = "modern", **overrides) -> DDPGConfig:
    """The named preset with overrides; parameter noise switches on actor layer norm.
    ConfigError for a value the agent cannot be built or trained with."""
    if preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; choose one of {sorted(PRESETS)}")
    overrides = {k: v for k, v in overrides.items() if v is not None}
    config = PRESETS[preset].replace(**overrides)
    check_config(config)
    if config.noise == "param" and not config.network.actor_layer_norm:
        config = config.replace(network={"actor_layer_norm": True})
    return config


def check_config(config: DDPGConfig) -> None:
    """ConfigError naming the option of the first value that torch, numpy or the replay buffer
    would refuse deeper down (a negative learning rate, an empty batch, a network too large, ...)."""
    if config.noise not in NOISE_KINDS:
        raise ConfigError(f"unknown noise {config.noise!r}; choose one of {NOISE_KINDS}")
    if config.algo not in ALGORITHMS:
        raise ConfigError(f"unknown algorithm {config.algo!r}; choose one of {ALGORITHMS}")
    if config.precision not in PRECISIONS:
        raise ConfigError(f"unknown precision {config.precision!r}; choose one of {PRECISIONS}")
    _check_numbers(config)
    _check_network(config)


def _check_numbers(config: DDPGConfig) -> None:
    for owner in (config, config.network):
        for f in dataclasses.fields(owner):
            value = getattr(owner, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise ConfigError(f"--{f.name.replace('_', '-')} must be a finite number, got {value}")
    not_negative = {"--bc-alpha": config.bc_alpha, "--actor-lr": config.actor_lr, "--critic-lr": config.critic_lr,
                    "--critic-weight-decay": config.critic_weight_decay, "--noise-sigma": config.noise_sigma,
                    "--learning-starts": config.learning_starts}
    for option, value in not_negative.items():
        if not value >= 0:
            raise ConfigError(f"{option} must be >= 0, got {value:g}")
    # policy_delay and param_noise_adapt_every count updates and steps modulo themselves.
    at_least_one = {"--batch-size": config.batch_size, "--buffer-size": config.buffer_size,
                    "--policy-delay": config.policy_delay, "--param-noise-adapt-every": config.param_noise_adapt_every}
    for option, value in at_least_one.items():
        if value < 1:
            raise ConfigError(f"{option} must be at least 1, got {value}")


def _check_network(config: DDPGConfig) -> None:
    hidden = config.network.hidden
    if not 1 <= len(hidden) <= MAX_HIDDEN_LAYERS or not all(1 <= units <= MAX_HIDDEN_WIDTH for units in hidden):
        raise ConfigError(f"--hidden needs 1 to {MAX_HIDDEN_LAYERS} layers, each 1 to {MAX_HIDDEN_WIDTH} wide, "
                          f"got {list(hidden)[:MAX_HIDDEN_LAYERS + 1]}")
    if not 0 <= config.network.critic_action_layer < len(hidden):
        raise ConfigError(f"--preset {config.preset} joins the action at the critic's hidden layer "
                          f"{config.network.critic_action_layer + 1}; --hidden {' '.join(map(str, hidden))} "
                          f"has {len(hidden)}")


def _typed_fields(cls: type, data, where: str) -> dict:
    """The fields of dataclass `cls` in `data` (a dict), each checked against its annotation."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where} must be a JSON object, got {type(data).__name__}")
    annotations = {f.name: f.type for f in dataclasses.fields(cls)}  # strings: `from __future__ import annotations`
    unknown = sorted(str(name) for name in data if name not in annotations)
    if unknown:
        raise ConfigError(f"{where} has unknown fields {unknown[:3]}")
    return {name: _typed(annotations[name], value, f"{where}.{name}") for name, value in data.items()}


def _typed(annotation: str, value, where: str):
    """`value` as the field annotated `annotation` holds it, or ConfigError."""
    shown = repr(value)[:60]
    if annotation == "NetworkConfig":
        return value  # its own fields are checked by the caller
    if annotation == "tuple[int, ...]":
        if not isinstance(value, (list, tuple)) or not all(type(v) is int for v in value):
            raise ConfigError(f"{where} must be a list of integers, got {shown}")
        return tuple(value)
    if annotation == "float | None" and value is None:
        return None
    if annotation in ("float", "float | None"):
        if type(value) not in (int, float) or not math.isfinite(value):
            raise ConfigError(f"{where} must be a finite number, got {shown}")
        return float(value)
    if type(value) is not {"bool": bool, "int": int, "str": str}[annotation]:
        raise ConfigError(f"{where} must be {'an' if annotation == 'int' else 'a'} {annotation}, got {shown}")
    return value
