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

A `ModelScale` is one factor per key for the whole model, the same in every episode (`trainer
robustness --mass-scale/--friction-scale/--gain-scale`, sim_node's mass_scale, friction_scale,
gain_scale): written as the key of the same name writes its factors (on every body with a mass,
every geom, every actuator), times the episode's draw where there is one.

No torch, no rclpy; mujoco is imported where a model is randomised (a task file is read
without it: 0.3 s of import).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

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

    def to_dict(self, randomization: Randomization) -> dict:
        """What sim_node's stats file says an episode drew: each key of `randomization`, its
        factors in element order (element_names), and the delay."""
        out: dict = {key: [float(f) for f in getattr(self, key)] for key in randomization.physics}
        if randomization.action_delay is not None:
            out["action_delay_s"] = self.action_delay_s
        return out


def draw(rng: np.random.Generator, randomization: Randomization, targets: Targets) -> Draw:
    """The episode's draws, key by key in KEYS' order (a key absent draws nothing)."""
    factors = {}
    for key in PHYSICS_KEYS:
        scaled = getattr(randomization, key)
        factors[key] = rng.uniform(scaled.low, scaled.high, len(targets.of(key))) if scaled else np.ones(0)
    delay = float(rng.uniform(*randomization.action_delay)) if randomization.action_delay else 0.0
    return Draw(**factors, action_delay_s=delay)


# --- one factor for the whole model ------------------------------------------------------
SCALE_KEYS = ("mass", "friction", "actuator_gain")
SCALE_NAMES = {"mass": "mass_scale", "friction": "friction_scale", "actuator_gain": "gain_scale"}
_SCALE_FIELDS = {"mass": ("bodies",), "friction": ("geoms",),
                 "actuator_gain": ("actuators", "gain_columns", "bias_columns")}


@dataclass(frozen=True)
class ModelScale:
    """One factor per key for the whole model, the same in every episode: a cell of `trainer
    robustness`'s --mass-scale, --friction-scale and --gain-scale, sim_node's mass_scale,
    friction_scale and gain_scale. It is written as the randomize key of the same name writes
    its factors, on every body with a mass, every geom and every actuator, and multiplies an
    episode's draw where there is one."""
    mass: float = 1.0
    friction: float = 1.0
    actuator_gain: float = 1.0

    @property
    def physics(self) -> tuple[str, ...]:
        """The keys that scale something (a factor of 1 leaves the model as it is)."""
        return tuple(key for key in SCALE_KEYS if getattr(self, key) != 1.0)

    def to_dict(self) -> dict:
        """By the names the user gave them (mass_scale, friction_scale, gain_scale)."""
        return {SCALE_NAMES[key]: getattr(self, key) for key in SCALE_KEYS}


NOMINAL = ModelScale()


class ModelRandomizer:
    """Writes draws, and a ModelScale on top, into one model (an env's own copy) from its
    nominal values, and restores them."""

    def __init__(self, model, randomization: Randomization | None):
        import mujoco

        self.model, self.randomization = model, randomization
        self.targets = resolve(model, randomization) if randomization else Targets()
        self.whole = Targets()  # every element of each key a ModelScale has scaled, resolved when first scaled
        self._covered: set[str] = set()
        self.nominal = {name: getattr(model, name).copy() for name in WRITTEN}
        self._scratch = mujoco.MjData(model)  # mj_setConst's workspace: the env's own data is left alone
        self._masses_scaled = False
        self._columns = self._actuator_columns()

    def apply(self, d: Draw | None, scale: ModelScale = NOMINAL) -> None:
        """The arrays from the nominal ones times `d`'s factors (None: no draw) times `scale`'s;
        a RandomizeError (nothing written) for a scale of actuators no one factor scales."""
        self._cover(scale)
        m, nominal = self.model, self.nominal
        mass = self._factors("mass", m.nbody, d, scale)
        m.body_mass[:] = nominal["body_mass"] * mass  # x 1.0 is exact: unscaled elements keep their bytes
        m.body_inertia[:] = nominal["body_inertia"] * mass[:, None]
        m.geom_friction[:, 0] = nominal["geom_friction"][:, 0] * self._factors("friction", m.ngeom, d, scale)
        damping = np.ones(m.nv)
        if d is not None and len(self.targets.dofs):
            damping[self.targets.dofs] = d.damping[self.targets.dof_joint]
        m.dof_damping[:] = nominal["dof_damping"] * damping
        gain = self._factors("actuator_gain", m.nu, d, scale)[:, None]
        for params, columns in zip(("actuator_gainprm", "actuator_biasprm"), self._columns):
            getattr(m, params)[:, :3] = nominal[params][:, :3] * np.where(columns, gain, 1.0)
        masses = len(self.targets.bodies) > 0 or scale.mass != 1.0
        self._derive(masses or self._masses_scaled)
        self._masses_scaled = masses

    def _factors(self, key: str, count: int, d: Draw | None, scale: ModelScale) -> np.ndarray:
        """Each element's factor: the draw's where the section names it, times the scale's on every element."""
        factors = np.ones(count)
        if d is not None and self.randomization is not None and getattr(self.randomization, key) is not None:
            factors[self.targets.of(key)] = getattr(d, key)
        if getattr(scale, key) != 1.0:
            factors[self.whole.of(key)] *= getattr(scale, key)
        return factors

    def _cover(self, scale: ModelScale) -> None:
        """The elements of each key `scale` is the first to scale: `all`, as the section reads it."""
        new = [key for key in scale.physics if key not in self._covered]
        if not new:
            return
        try:
            found = resolve(self.model, Randomization(**{key: Scaled(None, 1.0, 1.0) for key in new}))
        except RandomizeError as exc:  # an actuator with a muscle or user gain: the section's words, its key
            raise RandomizeError(f"{SCALE_NAMES[new[-1]]}: {str(exc).split(': ', 1)[-1]}") from None
        self.whole = replace(self.whole, **{f: getattr(found, f) for key in new for f in _SCALE_FIELDS[key]})
        self._covered.update(new)
        self._columns = self._actuator_columns()

    def _actuator_columns(self) -> tuple[np.ndarray, np.ndarray]:
        """Which of each actuator's first three gain and bias parameters its factor scales."""
        gain, bias = np.zeros((self.model.nu, 3), bool), np.zeros((self.model.nu, 3), bool)
        for targets in (self.targets, self.whole):
            gain[targets.actuators], bias[targets.actuators] = targets.gain_columns, targets.bias_columns
        return gain, bias

    def restore(self) -> None:
        for name, values in self.nominal.items():
            getattr(self.model, name)[:] = values
        self._derive(len(self.targets.bodies) > 0 or self._masses_scaled)
        self._masses_scaled = False

    def _derive(self, masses: bool) -> None:
        if masses:
            import mujoco

            mujoco.mj_setConst(self.model, self._scratch)  # 1.4 us (cart-pole) to 31 us (Humanoid-v5) a reset


def episode_rng(seed: int | None) -> np.random.Generator:
    return np.random.default_rng(None if seed is None else [STREAM, seed])


class RandomizedEnv(gym.Wrapper):
    """`env` with a Randomization drawn at each reset (None: none) and a ModelScale of the whole
    model on top (put it under PerturbedEnv, which applies the drawn action delay); `seed` seeds
    the draws until a reset gives one."""

    def __init__(self, env: gym.Env, randomization: Randomization | None, seed: int | None = None,
                 scale: ModelScale = NOMINAL):
        super().__init__(env)
        self.randomization = randomization
        self._name = env.spec.id if env.spec else type(env.unwrapped).__name__
        physics = randomization.physics if randomization else ()
        # envs.env_dt's reading, which this module cannot import: envs imports the task file, which imports it.
        if randomization and randomization.action_delay and not getattr(env.unwrapped, "dt", None):
            raise RandomizeError(f"randomize.action_delay: {self._name} has no env.dt, so no step to delay within")
        model = self._model(f"randomize.{physics[0]}", "randomise") if physics else None
        self.randomizer = ModelRandomizer(model, randomization) if physics else None
        self.rng = episode_rng(seed)
        self.current: Draw | None = None
        self.scale = NOMINAL
        if scale.physics:
            self.set_scale(scale)

    def _model(self, key: str, verb: str):
        model = getattr(self.env.unwrapped, "model", None)
        if not hasattr(model, "body_mass"):
            raise RandomizeError(f"{key}: {self._name} is not a MuJoCo env: it has no model to {verb}")
        return model

    def set_scale(self, scale: ModelScale) -> None:
        """The whole model times `scale` from the next step on, the episode's draw kept; the
        nominal model to the byte again once the scale and the section are both nominal. A
        RandomizeError (and nothing changed) where there is no MuJoCo model or an actuator that
        no one factor scales."""
        if scale.physics and self.randomizer is None:
            self.randomizer = ModelRandomizer(self._model(SCALE_NAMES[scale.physics[0]], "scale"),
                                              self.randomization)
        if self.randomizer is not None:
            self.randomizer.apply(self.current, scale)
        self.scale = scale

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.rng = episode_rng(seed)
        if self.randomization is not None:
            targets = self.randomizer.targets if self.randomizer else Targets()
            self.current = draw(self.rng, self.randomization, targets)
        if self.randomizer:
            self.randomizer.apply(self.current, self.scale)
        obs, info = self.env.reset(seed=seed, options=options)
        if self.randomization is not None and self.randomization.action_delay:
            info = {**info, EPISODE_DELAY_KEY: self.current.action_delay_s * 1e3}
        return self._observe(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._observe(obs), reward, terminated, truncated, info

    def _observe(self, obs: np.ndarray) -> np.ndarray:
        noise = self.randomization.observation_noise if self.randomization is not None else 0.0
        return obs if noise <= 0 else (obs + self.rng.normal(0.0, noise, obs.shape)).astype(obs.dtype)

    def restore(self) -> None:
        """The nominal model back, to the byte (the next reset draws again, and scales again)."""
        if self.randomizer:
            self.randomizer.restore()

    def close(self):
        self.restore()
        super().close()


def randomized_env_of(env: gym.Env) -> RandomizedEnv | None:
    """The RandomizedEnv among `env`'s wrappers, or None."""
    while isinstance(env, gym.Wrapper):
        if isinstance(env, RandomizedEnv):
            return env
        env = env.env
    return None


def randomization_of(env: gym.Env) -> Randomization | None:
    """The Randomization of the RandomizedEnv among `env`'s wrappers, or None."""
    found = randomized_env_of(env)
    return found.randomization if found is not None else None
