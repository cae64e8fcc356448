"""Domain randomisation: a task file's (or `trainer gym --randomize FILE`'s) `randomize:` section,
drawn at each reset from the episode's seed and written into the env's own copy of the model.

    randomize:
      mass: {bodies: all, scale: [0.7, 1.3]}          # each body's mass and inertia times its own factor
      friction: {geoms: all, scale: [0.5, 1.5]}       # each geom's sliding friction
      damping: {joints: all, scale: [0.8, 1.2]}       # each joint's dof damping
      actuator_gain: {actuators: all, scale: [0.8, 1.2]}  # each actuator's force (its strength)
      action_delay: [0.0, 0.02]                        # s, one per episode (PerturbedEnv's delay)
      observation_noise: 0.01                          # Gaussian std in the observation's units

Every key is optional; `all` or a list of names. Each factor is uniform in its `scale` and drawn
per element (body, geom, joint, actuator) in model order, from a generator seeded by the
episode's seed (a reset without a seed goes on from the last one's draws, as gymnasium's
np_random does), kept apart from the env's own stream so that the reset state of a seed is
the same with or without randomisation. Each draw is written from the nominal values kept at
the start, never onto the last draw; `restore` puts them back to the byte.

- mass: body_mass and body_inertia times the body's factor (its density scaled: the centre
  of mass stays), then mj_setConst for what MuJoCo derives from the masses (body_subtreemass,
  the invweights its constraint solver scales by, stat.meaninertia). `all` is every body with
  a mass: the world body (0) and massless bodies have none to scale, and naming one is refused.
- friction: geom_friction[:, 0]; MuJoCo's contact takes the larger of its two geoms'.
- damping: dof_damping of each of the joint's dofs (a ball joint's three, a free joint's six).
- actuator_gain: a motor-strength scale, so the actuator's force at any control and state is
  the factor times the nominal one: actuator_gainprm[0] (and [1:3] for an affine gain), and
  for an affine bias (position and velocity actuators: -kp q - kv qdot) biasprm[0:3] too, or
  a position servo would pull towards another target. Muscle and user gains or biases have no
  single strength parameter and are refused.
- action_delay: the episode's delay is added to PerturbedEnv's own (sim_node's inject_delay_ms,
  trainer gym's --action-delay-ms draw), which reads it from the reset's info
  (EPISODE_DELAY_KEY), so the delay has one mechanism.
- observation_noise: on what the actor sees (the reward is the clean observation's), drawn from
  the episode's generator, so the same seed and actions see the same noise.

No torch, no rclpy; mujoco is imported where a model is randomised (a task file is read
without it: 0.3 s of import).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from ddpg_ros.errors import UserInputError

SELECTORS = {"mass": "bodies", "friction": "geoms", "damping": "joints", "actuator_gain": "actuators"}
ONE = {"bodies": "body", "geoms": "geom", "joints": "joint", "actuators": "actuator"}
PHYSICS_KEYS = tuple(SELECTORS)
KEYS = (*PHYSICS_KEYS, "action_delay", "observation_noise")
# A factor above 100 is another robot, not a tolerance of this one: issue 36's widest held-out
# grid is mass x0.5-2.0.
MAX_SCALE = 100.0
# As sim_node's inject_delay_ms: past 10 s it is a stopped loop, and PerturbedEnv keeps delay / dt commands.
MAX_DELAY_S = 10.0
EPISODE_DELAY_KEY = "randomized_action_delay_ms"  # the reset's info: the episode's drawn delay, for PerturbedEnv
STREAM = 36  # beside the seed in the generator's entropy: the env's np_random(seed) is another stream


class RandomizeError(UserInputError):
    """A randomize section, or a file of one, that cannot be used; the message names the key."""


@dataclass(frozen=True)
class Scaled:
    """One physics key: the elements it names (None: all) and the range of their factors."""
    names: tuple[str, ...] | None
    low: float
    high: float


@dataclass(frozen=True)
class Randomization:
    mass: Scaled | None = None
    friction: Scaled | None = None
    damping: Scaled | None = None
    actuator_gain: Scaled | None = None
    action_delay: tuple[float, float] | None = None   # s
    observation_noise: float = 0.0

    @property
    def physics(self) -> tuple[str, ...]:
        """The physics keys given, in KEYS' order."""
        return tuple(key for key in PHYSICS_KEYS if getattr(self, key) is not None)

    @property
    def active(self) -> bool:
        return bool(self.physics) or self.action_delay is not None or self.observation_noise > 0

    def to_dict(self) -> dict:
        """The section as a task file writes it (what checkpoints and summary.json record)."""
        out: dict = {}
        for key in self.physics:
            scaled = getattr(self, key)
            names = "all" if scaled.names is None else list(scaled.names)
            out[key] = {SELECTORS[key]: names, "scale": [scaled.low, scaled.high]}
        if self.action_delay is not None:
            out["action_delay"] = list(self.action_delay)
        if self.observation_noise > 0:
            out["observation_noise"] = self.observation_noise
        return out

    def describe(self, model=None) -> list[str]:
        """What `trainer check-task` prints, one line per key; with the (mujoco) `model`, `all` says what it is there."""
        every = element_names(model, self) if model is not None else {}
        what = {"mass": "mass and inertia", "friction": "sliding friction", "damping": "dof damping",
                "actuator_gain": "force (motor strength)"}
        lines = []
        for key in self.physics:
            scaled = getattr(self, key)
            names = ", ".join(scaled.names) if scaled.names else f"all{_in_brackets(every.get(key))}"
            lines.append(f"  {key}: {SELECTORS[key]} {names}: {what[key]} x uniform [{scaled.low:g}, "
                         f"{scaled.high:g}], one factor each")
        if self.action_delay is not None:
            lines.append(f"  action_delay: uniform [{self.action_delay[0]:g}, {self.action_delay[1]:g}] s per episode")
        if self.observation_noise > 0:
            lines.append(f"  observation_noise: Gaussian std {self.observation_noise:g} in the observation's units")
        return lines


def _in_brackets(names: list[str] | None) -> str:
    return f" ({_listed(names)})" if names else ""


def parse_randomize(value, where: str = "randomize") -> Randomization | None:
    """The section's mapping checked into a Randomization; None when it randomises nothing (an
    empty `randomize:` included)."""
    if value is None:
        return None
    if not isinstance(value, dict):
        raise RandomizeError(f"{where}: must be a mapping of {', '.join(KEYS)}, not {_shown(value)}")
    unknown = [str(k) for k in value if k not in KEYS]
    if unknown:
        raise RandomizeError(f"{where}: unknown key(s) {', '.join(unknown)} (the keys are {', '.join(KEYS)})")
    given = {key: _scaled(f"{where}.{key}", SELECTORS[key], value[key]) for key in PHYSICS_KEYS if key in value}
    if "action_delay" in value:
        given["action_delay"] = _range(f"{where}.action_delay", value["action_delay"], 0.0, MAX_DELAY_S, " s")
    if "observation_noise" in value:
        noise = _number(f"{where}.observation_noise", value["observation_noise"])
        if noise < 0:
            raise RandomizeError(f"{where}.observation_noise: must be >= 0, not {noise:g}")
        given["observation_noise"] = noise
    randomization = Randomization(**given)
    return randomization if randomization.active else None


def _scaled(where: str, selector: str, value) -> Scaled:
    if not isinstance(value, dict):
        raise RandomizeError(f"{where}: must be {{{selector}: all | [names], scale: [low, high]}}, "
                             f"not {_shown(value)}")
    unknown, missing = [str(k) for k in value if k not in (selector, "scale")], [
        k for k in (selector, "scale") if k not in value]
    if unknown or missing:
        said = f"unknown key(s) {', '.join(unknown)}" if unknown else f"missing key(s) {', '.join(missing)}"
        raise RandomizeError(f"{where}: {said} (the keys are {selector}, scale)")
    names = value[selector]
    if names != "all":
        if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
            raise RandomizeError(f"{where}.{selector}: must be all or a non-empty list of names, not {_shown(names)}")
        if len(set(names)) != len(names):
            raise RandomizeError(f"{where}.{selector}: names one twice: {names}")
    low, high = _range(f"{where}.scale", value["scale"], 0.0, MAX_SCALE, "", above=True)
    return Scaled(None if names == "all" else tuple(names), low, high)


def _range(where: str, value, least: float, most: float, unit: str, above: bool = False) -> tuple[float, float]:
    """[low, high] with least <= low (least < low when `above`) <= high <= most."""
    if not isinstance(value, list) or len(value) != 2:
        raise RandomizeError(f"{where}: must be [low, high], not {_shown(value)}")
    low, high = _number(where, value[0]), _number(where, value[1])
    if low < least or (above and low == least):
        raise RandomizeError(f"{where}: low {low:g} must be {'>' if above else '>='} {least:g}{unit}")
    if low > high:
        raise RandomizeError(f"{where}: low {low:g} is above high {high:g}")
    if high > most:
        raise RandomizeError(f"{where}: high {high:g} is above the largest allowed, {most:g}{unit}")
    return low, high


def _number(where: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise RandomizeError(f"{where}: must be a finite number, not {_shown(value)}")
    return float(value)


def _shown(value) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


# --- the model ------------------------------------------------------------------------
WRITTEN = ("body_mass", "body_inertia", "geom_friction", "dof_damping", "actuator_gainprm", "actuator_biasprm")


@dataclass(frozen=True)
class Targets:
    """The model's indices each physics key writes: bodies, geoms, dofs (with the factor of the
    joint each belongs to) and actuators (with which of their gain and bias parameters scale)."""
    bodies: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    geoms: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    dofs: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    dof_joint: np.ndarray = field(default_factory=lambda: np.zeros(0, int))   # index into the joints' factors
    joints: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    actuators: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    gain_columns: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), bool))
    bias_columns: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), bool))

    def of(self, key: str) -> np.ndarray:
        """The model indices of the elements `key` draws one factor each for."""
        return {"mass": self.bodies, "friction": self.geoms, "damping": self.joints, "actuator_gain": self.actuators}[key]


def resolve(model, randomization: Randomization) -> Targets:
    """The section's names in `model` (a mujoco.MjModel); RandomizeError names the first it lacks."""
    import mujoco  # lazy: see the module docstring

    found = {}
    if randomization.mass:
        found["bodies"] = _massive_bodies(model, randomization.mass.names)
    if randomization.friction:
        found["geoms"] = _ids(model, mujoco.mjtObj.mjOBJ_GEOM, model.ngeom, "friction", "geoms",
                              randomization.friction.names)
    if randomization.damping:
        joints = _ids(model, mujoco.mjtObj.mjOBJ_JOINT, model.njnt, "damping", "joints", randomization.damping.names)
        counts = [_dof_count(model, j) for j in joints]
        found["dofs"] = np.array([model.jnt_dofadr[j] + k for j, n in zip(joints, counts) for k in range(n)], int)
        found["dof_joint"] = np.repeat(np.arange(len(joints)), counts)
        found["joints"] = joints
    if randomization.actuator_gain:
        found.update(_actuators(model, randomization.actuator_gain.names))
    return Targets(**found)


def _ids(model, kind, count: int, key: str, selector: str, names) -> np.ndarray:
    import mujoco

    every = [mujoco.mj_id2name(model, kind, i) or f"#{i}" for i in range(count)]
    if names is None:
        return np.arange(count)
    for name in names:
        if name not in every:
            raise RandomizeError(f"randomize.{key}.{selector}: the model has no {ONE[selector]} {name!r} "
                                 f"(its {selector}: {_listed(every)})")
    return np.array([every.index(name) for name in names], int)


def _massive_bodies(model, names) -> np.ndarray:
    import mujoco

    ids = _ids(model, mujoco.mjtObj.mjOBJ_BODY, model.nbody, "mass", "bodies", names)
    if names is None:
        return ids[model.body_mass[ids] > 0]  # the world body and massless ones: nothing to scale
    for name, i in zip(names, ids):
        if not model.body_mass[i] > 0:
            raise RandomizeError(f"randomize.mass.bodies: body {name!r} has no mass to scale"
                                 f"{' (it is the world body)' if i == 0 else ''}")
    return ids


def _dof_count(model, joint: int) -> int:
    import mujoco

    return {mujoco.mjtJoint.mjJNT_FREE: 6, mujoco.mjtJoint.mjJNT_BALL: 3}.get(int(model.jnt_type[joint]), 1)


def _actuators(model, names) -> dict:
    import mujoco

    ids = _ids(model, mujoco.mjtObj.mjOBJ_ACTUATOR, model.nu, "actuator_gain", "actuators", names)
    gains = {int(mujoco.mjtGain.mjGAIN_FIXED): [True, False, False], int(mujoco.mjtGain.mjGAIN_AFFINE): [True] * 3}
    biases = {int(mujoco.mjtBias.mjBIAS_NONE): [False] * 3, int(mujoco.mjtBias.mjBIAS_AFFINE): [True] * 3}
    for i in ids:
        gain, bias = int(model.actuator_gaintype[i]), int(model.actuator_biastype[i])
        if gain not in gains or bias not in biases:
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, i) or f"#{i}"
            raise RandomizeError(f"randomize.actuator_gain.actuators: {name!r} has a muscle or user gain or bias, "
                                 "which no one factor scales (motor, position, velocity and affine ones do)")
    return {"actuators": ids,
            "gain_columns": np.array([gains[int(model.actuator_gaintype[i])] for i in ids], bool).reshape(-1, 3),
            "bias_columns": np.array([biases[int(model.actuator_biastype[i])] for i in ids], bool).reshape(-1, 3)}


def _listed(names: list[str]) -> str:
    return ", ".join(names[:20]) + (f", ... ({len(names)} in all)" if len(names) > 20 else "")


def element_names(model, randomization: Randomization) -> dict[str, list[str]]:
    """Each physics key's elements in `model`, by name (#index for an unnamed one), in draw order."""
    import mujoco

    kinds = {"mass": mujoco.mjtObj.mjOBJ_BODY, "friction": mujoco.mjtObj.mjOBJ_GEOM,
             "damping": mujoco.mjtObj.mjOBJ_JOINT, "actuator_gain": mujoco.mjtObj.mjOBJ_ACTUATOR}
    targets = resolve(model, randomization)
    return {key: [mujoco.mj_id2name(model, kinds[key], int(i)) or f"#{i}" for i in targets.of(key)]
            for key in randomization.physics}


@dataclass(frozen=True)
class Draw:
    """One episode's factors (per element, in Targets' order) and delay."""
    mass: np.ndarray
    friction: np.ndarray
    damping: np.ndarray
    actuator_gain: np.ndarray
    action_delay_s: float = 0.0


def draw(rng: np.random.Generator, randomization: Randomization, targets: Targets) -> Draw:
    """The episode's draws, key by key in KEYS' order (a key absent draws nothing)."""
    factors = {}
    for key in PHYSICS_KEYS:
        scaled = getattr(randomization, key)
        factors[key] = rng.uniform(scaled.low, scaled.high, len(targets.of(key))) if scaled else np.ones(0)
    delay = float(rng.uniform(*randomization.action_delay)) if randomization.action_delay else 0.0
    return Draw(**factors, action_delay_s=delay)


class ModelRandomizer:
    """Writes draws into one model (an env's own copy) from its nominal values, and restores them."""

    def __init__(self, model, randomization: Randomization):
        import mujoco

        self.model, self.randomization = model, randomization
        self.targets = resolve(model, randomization)
        self.nominal = {name: getattr(model, name).copy() for name in WRITTEN}
        self._scratch = mujoco.MjData(model)  # mj_setConst's workspace: the env's own data is left alone

    def apply(self, d: Draw) -> None:
        m, t, nominal = self.model, self.targets, self.nominal
        m.body_mass[t.bodies] = nominal["body_mass"][t.bodies] * d.mass
        m.body_inertia[t.bodies] = nominal["body_inertia"][t.bodies] * d.mass[:, None]
        m.geom_friction[t.geoms, 0] = nominal["geom_friction"][t.geoms, 0] * d.friction
        m.dof_damping[t.dofs] = nominal["dof_damping"][t.dofs] * d.damping[t.dof_joint]
        for params, columns in (("actuator_gainprm", t.gain_columns), ("actuator_biasprm", t.bias_columns)):
            scale = np.where(columns, d.actuator_gain[:, None], 1.0)
            getattr(m, params)[t.actuators, :3] = nominal[params][t.actuators, :3] * scale
        self._derive()

    def restore(self) -> None:
        for name, values in self.nominal.items():
            getattr(self.model, name)[:] = values
        self._derive()

    def _derive(self) -> None:
        if len(self.targets.bodies):
            import mujoco

            mujoco.mj_setConst(self.model, self._scratch)  # 1.4 us (cart-pole) to 31 us (Humanoid-v5) a reset


def episode_rng(seed: int | None) -> np.random.Generator:
    return np.random.default_rng(None if seed is None else [STREAM, seed])


class RandomizedEnv(gym.Wrapper):
    """`env` with a Randomization drawn at each reset (put it under PerturbedEnv, which applies
    the drawn action delay); `seed` seeds the draws until a reset gives one."""

    def __init__(self, env: gym.Env, randomization: Randomization, seed: int | None = None):
        super().__init__(env)
        self.randomization = randomization
        name = env.spec.id if env.spec else type(env.unwrapped).__name__
        model = getattr(env.unwrapped, "model", None)
        if randomization.physics and not hasattr(model, "body_mass"):
            raise RandomizeError(f"randomize.{randomization.physics[0]}: {name} is not a MuJoCo env: "
                                 "it has no model to randomise")
        # envs.env_dt's reading, which this module cannot import: envs imports the task file, which imports it.
        if randomization.action_delay and not getattr(env.unwrapped, "dt", None):
            raise RandomizeError(f"randomize.action_delay: {name} has no env.dt, so no step to delay within")
        self.randomizer = ModelRandomizer(model, randomization) if randomization.physics else None
        self.rng = episode_rng(seed)
        self.current: Draw | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.rng = episode_rng(seed)
        targets = self.randomizer.targets if self.randomizer else Targets()
        self.current = draw(self.rng, self.randomization, targets)
        if self.randomizer:
            self.randomizer.apply(self.current)
        obs, info = self.env.reset(seed=seed, options=options)
        if self.randomization.action_delay:
            info = {**info, EPISODE_DELAY_KEY: self.current.action_delay_s * 1e3}
        return self._observe(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._observe(obs), reward, terminated, truncated, info

    def _observe(self, obs: np.ndarray) -> np.ndarray:
        noise = self.randomization.observation_noise
        return obs if noise <= 0 else (obs + self.rng.normal(0.0, noise, obs.shape)).astype(obs.dtype)

    def restore(self) -> None:
        """The nominal model back, to the byte (the next reset draws again)."""
        if self.randomizer:
            self.randomizer.restore()

    def close(self):
        self.restore()
        super().close()


def randomization_of(env: gym.Env) -> Randomization | None:
    """The Randomization of the RandomizedEnv among `env`'s wrappers, or None."""
    while isinstance(env, gym.Wrapper):
        if isinstance(env, RandomizedEnv):
            return env.randomization
        env = env.env
    return None

