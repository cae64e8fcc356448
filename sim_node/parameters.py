"""sim_node's parameters: one dataclass, declared and checked by ddpg_ros.ros.parameters.

Live ones (`ros2 param set /sim_node rate_hz 50.0`) apply from the next tick; the rest
shape the node at start-up (the env, the mode, what it publishes) and are read-only.
"""

from __future__ import annotations

from dataclasses import dataclass

from ddpg_ros.parameter_spec import (LONGEST_WAIT_S, NodeParameterSet, above, at_least, every, finite, one_of,
                                     parameter, user_file_path, user_path_text)
from ddpg_ros.randomization import MAX_SCALE
from ddpg_ros.task.task_file import is_task_path


def _probability(v) -> str | None:
    return finite(v) or (None if 0 <= v <= 1 else f"must be in [0, 1], got {v:g}")


def _env_id(v) -> str | None:
    """A gymnasium id, or a task file's path (which ~ expands)."""
    return user_file_path(v) if is_task_path(v) else None


MODES = ("realtime", "lockstep")
FALLBACKS = ("hold", "zero")
# 1 kHz is already beyond this loop on 2 cores (docs/latency.md: a 0.6 ms round trip); at 100 kHz
# every tick is late before it starts, whatever the machine, and 1e300 makes the period 0.
MAX_RATE_HZ = 100_000.0


def _rate(value) -> str | None:
    """0 (the env's own rate), or a rate whose period is at most LONGEST_WAIT_S: 6.6e-201 Hz passed
    a check of >= 0 and made a period the lean wait could not hold in 64 bits."""
    refused = at_least(0.0, MAX_RATE_HZ)(value)
    if refused is None and 0.0 < value < 1.0 / LONGEST_WAIT_S:
        return f"must be 0 (the env's rate) or at least {1.0 / LONGEST_WAIT_S:.3g} Hz (a tick an hour), got {value:g}"
    return refused
# A delay past 10 s is a stopped loop, not a delay, and PerturbedEnv keeps delay / dt past commands
# (1e300 ms or inf overflows that count).
MAX_DELAY_MS = 10_000.0
# obs_noise is in units of obs_noise_scale: 1000 of them drowns any observation already, and the
# product (at most 1e12 with a scale of 1e9, a sensor's std in its own units) stays far inside
# float32 (3.4e38), which the published observation is: beyond, noise of inf sends inf.
MAX_OBS_NOISE = 1_000.0
MAX_OBS_NOISE_SCALE = 1e9
# Four rings of float64 samples (latency, lateness, physics, publish): 10 million is 320 MB, a day
# at 100 Hz; np.zeros of 2**62 is a MemoryError at start.
MAX_STATS_WINDOW = 10_000_000


@dataclass(frozen=True)
class SimParameters(NodeParameterSet):
    env_id: str = parameter("Pendulum-v1", "gymnasium id of an env with a Box action space, or the path of a "
                            "task file (.yaml: docs/tasks.md)", check=_env_id)
    seed: int = parameter(0, "seed of the first reset and of the action space",
                          check=at_least(0))  # numpy and gymnasium refuse a negative seed
    seed_every_episode: bool = parameter(False, "reset episode k with seed + k, as trainer eval and trainer "
                                         "robustness do (false: only the first reset is seeded)")
    mode: str = parameter("realtime", "realtime (fixed rate) | lockstep (step on each answer)",
                          check=one_of(*MODES))
    rate_hz: float = parameter(0.0, "loop rate in realtime mode; 0 = 1/env.dt", live=True, check=_rate)
    action_timeout: float = parameter(0.1, "lockstep: seconds to wait for an answer before the fallback",
                                      live=True, check=above(0.0, LONGEST_WAIT_S))
    fallback: str = parameter("hold", "action when none valid arrived: hold (last applied) | zero",
                              live=True, check=one_of(*FALLBACKS))
    max_episode_steps: int = parameter(0, "time limit of an episode; 0 = the env's own", check=at_least(0))
    interface: str = parameter("ddpg_ros", "ddpg_ros: Observation out, Action in; ros2_control: also "
                               "joint_states at each step, and the actions from "
                               "forward_command_controller/commands (Float64MultiArray)",
                               check=one_of("ddpg_ros", "ros2_control"))
    publish_joint_states: bool = parameter(True, "publish joint_states (MuJoCo envs)")
    publish_clock: bool = parameter(False, "publish simulated time on /clock and stamp with it")
    max_steps: int = parameter(0, "stop after this many physics steps; 0 = run until stopped", check=at_least(0))
    max_episodes: int = parameter(0, "stop once this many episodes have ended; 0 = run until stopped",
                                  check=at_least(0))
    # Perturbations of a real loop (trainer robustness --live; ddpg_ros.perturbation says what each does).
    obs_noise: float = parameter(0.0, "Gaussian noise on each published observation: obs_noise x "
                                 "obs_noise_scale (per dimension) std", live=True,
                                 check=at_least(0.0, MAX_OBS_NOISE))
    obs_noise_scale: list[float] = parameter([1.0], "obs_noise's unit: one value for every dimension, or one "
                                             "per dimension (e.g. each dimension's std)",
                                             check=every(at_least(0.0, MAX_OBS_NOISE_SCALE)))
    inject_delay_ms: float = parameter(0.0, "the previous action holds for the first inject_delay_ms of each "
                                       "step (in the physics substeps; beyond the env's dt, whole steps)",
                                       live=True, check=at_least(0.0, MAX_DELAY_MS))
    randomize: str = parameter("", "a YAML file holding a randomize: section (or a task file with one; "
                               "docs/tasks.md): each episode's masses, friction, damping, motor strength, delay and "
                               "noise drawn from its seed; '' = the nominal model", check=user_file_path)
    # Whole-model scales (trainer robustness --live's --mass-scale, --friction-scale, --gain-scale), as
    # ddpg_ros.randomization's ModelScale writes them: on top of randomize's draw, the model's own
    # bytes again once all three are 1.
    mass_scale: float = parameter(1.0, "every body's mass and inertia times this, the whole model (on top of "
                                  "randomize's draw; MuJoCo envs); from the next step", live=True,
                                  check=above(0.0, MAX_SCALE))
    friction_scale: float = parameter(1.0, "every geom's sliding friction times this (as mass_scale)", live=True,
                                      check=above(0.0, MAX_SCALE))
    gain_scale: float = parameter(1.0, "every actuator's force (its gain, and an affine bias) times this: the "
                                  "motors' strength (as mass_scale)", live=True, check=above(0.0, MAX_SCALE))
    drop_rate: float = parameter(0.0, "probability that a valid answer is dropped and the fallback applies "
                                 "(counted as dropped, flagged fallback_action)", live=True, check=_probability)
    wait_for_policy: bool = parameter(True, "start only once one node both subscribes to observation and "
                                      "publishes action")
    wait_for_recorder: bool = parameter(False, "with wait_for_policy: also wait for another node that "
                                        "subscribes to both observation and action (a recorder), so that it "
                                        "records from the first message")
    min_subscribers: int = parameter(1, "with wait_for_policy: observation subscribers to wait for",
                                     check=at_least(0))
    diagnostics_period: float = parameter(1.0, "seconds between /diagnostics messages", live=True,
                                          check=above(0.0, LONGEST_WAIT_S))
    stats_file: str = parameter("", "write the final statistics as JSON here at exit", check=user_path_text)
    latency_file: str = parameter("", "write every round-trip latency (seconds, .npy) here at exit",
                                  check=user_path_text)
    stats_window: int = parameter(20000, "latency samples kept for percentiles (the most recent)",
                                  check=at_least(1, MAX_STATS_WINDOW))
    lean_wait: bool = parameter(True, "wait for actions on a lean wait set (false: executor spin_once)")
    gc_in_slack: bool = parameter(True, "garbage-collect only in slack time")
    housekeeping_period: float = parameter(0.1, "seconds between executor spins in slack time",
                                           check=above(0.0, LONGEST_WAIT_S))
