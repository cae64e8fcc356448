"""sim_node's loop in-process (sim_node/loop.py): real gymnasium physics, no ROS, a clock
the test moves by hand. Each step is compared with a twin env stepped directly."""

from __future__ import annotations

import dataclasses
import logging

import gymnasium as gym
import numpy as np
import pytest

from ddpg_ros.errors import ConfigError
from helpers.models import model_bytes
from sim_node import action_gate as gate
from sim_node.loop import SimLoop
from sim_node.parameters import SimParameters
from sim_node.schedule import DEFAULT_DT
from sim_node.sim_env import make_sim_env


class HandClock:
    """Monotonic seconds that move only when the test moves them."""

    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class KeptRecords:
    """The loop's output, kept: stamped with simulated time; each publish may take `publish_s`."""

    def __init__(self, clock: HandClock):
        self.clock = clock
        self.records = []
        self.publish_s = 0.0

    def stamp_ns(self, sim_time_ns: int) -> int:
        return sim_time_ns

    def compose(self, record):
        return record

    def publish(self, record) -> None:
        self.records.append(record)
        self.clock.now += self.publish_s

    def before_step(self) -> None:
        pass


def make_loop(env=None, **changes) -> SimLoop:
    params = SimParameters.defaults(**changes)
    clock = HandClock()
    return SimLoop(env or make_sim_env(params), params, KeptRecords(clock), logging.getLogger(__name__), clock)


def twin_of(loop: SimLoop):
    """An env made as the loop's was, reset as its first episode was."""
    twin = make_sim_env(loop.params)
    obs, _ = twin.reset(seed=loop.params.seed)
    return twin, obs


def last(loop: SimLoop):
    return loop.output.records[-1]


def key_of(record) -> tuple[int, int, int]:
    """What an answer to `record` echoes: its episode, step and stamp."""
    return record.episode, record.step, record.stamp_ns


def answer(loop: SimLoop, values) -> None:
    """A policy's answer to the current observation, received now."""
    loop.on_action(key_of(last(loop)), values, loop.clock())


@pytest.mark.parametrize("env_id", ["Pendulum-v1", "InvertedPendulum-v5"])
def test_a_lockstep_tick_with_a_valid_answer_steps_the_env_as_env_step_does(env_id):
    loop = make_loop(env_id=env_id, mode="lockstep", seed=3)
    loop.start()
    twin, obs = twin_of(loop)
    np.testing.assert_array_equal(last(loop).observation, obs)
    for step in range(1, 6):
        action = np.array([0.4 * step - 1.0])
        answer(loop, action)
        assert loop.advance(loop.clock()) is None  # answered: it ticks at once
        obs, reward, terminated, truncated, _ = twin.step(action)
        record = last(loop)
        assert (record.episode, record.step, record.fallback_action) == (0, step, False)
        np.testing.assert_array_equal(record.observation, obs)
        assert (record.reward, record.terminated, record.truncated) == (reward, terminated, truncated)
    assert loop.stats.misses == 0 and loop.stats.latency.count == 5
    assert len(loop.latencies()) == 5 and loop.current_step() == (0, 5)


@pytest.mark.parametrize("fallback, applied", [("hold", 1.5), ("zero", 0.0)])
def test_a_miss_applies_the_fallback_and_says_so(fallback, applied):
    loop = make_loop(mode="lockstep", fallback=fallback, action_timeout=0.1)
    loop.start()
    twin, _ = twin_of(loop)
    answer(loop, [1.5])
    loop.advance(loop.clock())
    twin.step(np.array([1.5]))
    assert loop.advance(0.05) == (0.1, True)  # waiting for the answer until the timeout, in slack time
    assert loop.advance(0.1) is None          # none came: the fallback
    obs, *_ = twin.step(np.array([applied]))
    assert last(loop).fallback_action and loop.stats.misses == 1
    np.testing.assert_array_equal(last(loop).observation, obs)


def test_drop_rate_drops_valid_answers_and_counts_them_as_dropped_not_missed():
    loop = make_loop(mode="lockstep", fallback="zero", drop_rate=1.0)
    loop.start()
    twin, _ = twin_of(loop)
    answer(loop, [1.0])
    loop.advance(loop.clock())
    obs, *_ = twin.step(np.array([0.0]))
    assert last(loop).fallback_action
    assert (loop.stats.dropped, loop.stats.misses) == (1, 0)
    np.testing.assert_array_equal(last(loop).observation, obs)


def test_answers_to_the_current_observation_that_cannot_be_applied_are_counted_by_reason():
    loop = make_loop(mode="lockstep")
    loop.start()
    episode, step, stamp = key_of(last(loop))
    loop.on_action((episode, step, stamp + 1), [0.5], 0.0)
    loop.on_action((episode, step + 5, stamp), [0.5], 0.0)
    answer(loop, [0.5, 0.5])
    answer(loop, [float("nan")])
    assert loop.pending.answer is None
    answer(loop, [5.0])  # clamped into [-2, 2], and applied
    answer(loop, [0.5])  # a second answer to the same step: the first one stands
    np.testing.assert_array_equal(loop.pending.answer, [2.0])
    assert loop.stats.rejected == {gate.STAMP_MISMATCH: 1, gate.UNKNOWN_STEP: 1, gate.WRONG_LENGTH: 1,
                                   gate.NON_FINITE: 1, gate.CLAMPED: 1, gate.DUPLICATE: 1}


def test_answers_to_earlier_observations_are_late_or_stale():
    loop = make_loop(mode="lockstep")
    loop.start()
    first = key_of(last(loop))
    loop.tick()
    loop.on_action(first, [0.5], 0.0)  # the previous step's answer, after its tick
    assert loop.stats.rejected[gate.LATE] == 1 and loop.stats.latency.count == 1  # late answers are timed
    loop.tick()
    loop.on_action(first, [0.5], 0.0)
    assert loop.stats.rejected[gate.STALE] == 1 and loop.pending.answer is None


def test_an_answer_to_a_terminal_observation_is_counted_and_the_next_tick_resets():
    loop = make_loop(mode="lockstep", max_episode_steps=2)
    loop.start()
    loop.tick()
    loop.tick()
    assert last(loop).truncated
    answer(loop, [0.5])
    assert loop.stats.rejected[gate.TERMINAL] == 1 and loop.pending.answer is None
    loop.tick()
    assert (last(loop).episode, last(loop).step) == (1, 0)


def test_commands_apply_the_newest_and_are_timed_from_the_first():
    loop = make_loop(mode="lockstep")
    loop.start()
    twin, _ = twin_of(loop)
    loop.on_command([0.5], 0.001)
    loop.on_command([1.0], 0.002)
    assert loop.advance(0.002) is None
    obs, *_ = twin.step(np.array([1.0]))
    np.testing.assert_array_equal(last(loop).observation, obs)
    assert loop.stats.latency.count == 1 and loop.stats.latency.max == pytest.approx(0.001)


def test_the_realtime_schedule_waits_for_the_answer_until_half_a_period_then_is_slack():
    loop = make_loop(rate_hz=10.0)
    loop.start()
    assert loop.advance(0.01) == (0.05, False)  # only an answer (or the half-period mark) wakes it
    answer(loop, [0.5])
    assert loop.advance(0.02) == (pytest.approx(0.1), True)   # answered: slack until the tick
    assert loop.advance(0.095) == (pytest.approx(0.1), False)  # too close to the tick for housekeeping
    assert loop.advance(0.1) is None and loop.stats.misses == 0


def test_the_realtime_schedule_skips_ahead_after_an_overrun():
    loop = make_loop(rate_hz=100.0)
    loop.start()
    loop.output.publish_s = 0.035  # the tick at 10 ms ends at 45 ms: past the ticks at 20, 30, 40 ms
    loop.clock.now = 0.01
    assert loop.advance(0.01) is None
    assert loop.stats.overruns == 1 and loop.schedule.next_tick == pytest.approx(0.05)
    loop.output.publish_s = 0.0
    assert loop.advance(loop.clock()) is not None  # no burst of the ticks it missed
    assert loop.stats.ticks == 1 and loop.stats.misses == 1


def test_episode_returns_are_recorded_on_termination_and_on_a_reset_asked_for_mid_episode():
    loop = make_loop(mode="lockstep", max_episode_steps=3, max_episodes=2)
    loop.start()
    twin, _ = twin_of(loop)
    returns = []
    for steps in (3, 2):
        total = 0.0
        for _ in range(steps):
            answer(loop, [1.0])
            loop.tick()
            total += twin.step(np.array([1.0]))[1]
        returns.append(total)
        if steps == 3:
            assert last(loop).truncated and loop.stats.episode_returns == pytest.approx(returns[:1])
            loop.tick()  # the reset
            twin.reset()
    assert not loop.done()
    assert loop.request_reset() == 2  # the episode it starts
    assert loop.settled()             # nothing more to wait for: the next tick resets
    loop.tick()
    assert loop.stats.episode_returns == pytest.approx(returns) and last(loop).episode == 2
    assert loop.done()


def test_a_live_rate_change_puts_the_next_tick_on_the_new_period():
    loop = make_loop(rate_hz=20.0)
    loop.start()
    loop.clock.now = 0.05
    assert loop.advance(0.05) is None
    assert loop.set_params(dataclasses.replace(loop.params, rate_hz=10.0)) is None
    assert loop.schedule.next_tick == pytest.approx(0.15)  # the last tick plus the new period
    assert loop.advance(0.1)[0] == pytest.approx(0.15)
    assert loop.advance(0.151) is None
    assert loop.statistics()["rate_hz"] == 10.0 and loop.params.rate_hz == 10.0


def test_a_live_change_the_env_cannot_take_is_refused_and_changes_nothing():
    loop = make_loop(env_id="MountainCarContinuous-v0", rate_hz=50.0)
    before = loop.params
    assert "has no env.dt to take the rate from" in loop.set_params(dataclasses.replace(before, rate_hz=0.0))
    assert "inject_delay_ms has no step" in loop.set_params(dataclasses.replace(before, inject_delay_ms=5.0))
    assert loop.params is before and loop.timing.rate_hz == 50.0


def test_a_live_model_scale_applies_from_the_next_step_and_1_gives_the_model_back_to_the_byte():
    """mass_scale, friction_scale and gain_scale set live write the whole model at once (the
    step after runs on it), the statistics say them, and all three back at 1 the model is the
    compiled one to the byte; an env without a MuJoCo model refuses one and nothing changes."""
    loop = make_loop(env_id="HalfCheetah-v5", mode="lockstep")
    model = loop.env.unwrapped.model
    fresh, mass, gain = model_bytes(model), model.body_mass.copy(), model.actuator_gainprm[:, 0].copy()
    loop.start()
    assert loop.set_params(dataclasses.replace(loop.params, mass_scale=2.0, friction_scale=0.5, gain_scale=1.5)) is None
    np.testing.assert_array_equal(model.body_mass, mass * 2.0)
    np.testing.assert_array_equal(model.actuator_gainprm[:, 0], gain * 1.5)
    assert loop.statistics()["model_scale"] == {"mass_scale": 2.0, "friction_scale": 0.5, "gain_scale": 1.5}
    loop.request_reset()
    loop.tick()
    assert loop.episode == 1 and np.array_equal(model.body_mass, mass * 2.0)  # a new episode keeps it
    assert loop.set_params(dataclasses.replace(loop.params, mass_scale=1.0, friction_scale=1.0, gain_scale=1.0)) is None
    assert model_bytes(model) == fresh
    pendulum = make_loop()
    before = pendulum.params
    reason = pendulum.set_params(dataclasses.replace(before, mass_scale=2.0, rate_hz=5.0))
    assert reason == "mass_scale: Pendulum-v1 is not a MuJoCo env: it has no model to scale"
    assert pendulum.params is before and pendulum.timing.rate_hz == 20.0


def test_an_env_with_no_dt_steps_lockstep_at_the_default_period_and_needs_a_rate_for_realtime():
    loop = make_loop(env_id="MountainCarContinuous-v0", mode="lockstep")
    loop.start()
    loop.tick()
    assert last(loop).stamp_ns == round(DEFAULT_DT * 1e9) and "rate=50.0 Hz" in loop.describe()
    with pytest.raises(ConfigError, match="set rate_hz"):
        make_loop(env_id="MountainCarContinuous-v0", mode="realtime")


@pytest.mark.parametrize("seed_every_episode", [True, False])
def test_seed_every_episode_seeds_episode_k_with_seed_plus_k(seed_every_episode):
    loop = make_loop(mode="lockstep", seed=7, seed_every_episode=seed_every_episode, max_episode_steps=1)
    loop.start()
    twin = make_sim_env(loop.params)
    for episode in range(3):
        seeded = seed_every_episode or episode == 0
        obs, _ = twin.reset(seed=7 + episode if seeded else None)
        assert (last(loop).episode, last(loop).step) == (episode, 0)
        np.testing.assert_array_equal(last(loop).observation, obs)
        loop.tick()  # the episode's one step
        loop.tick()  # the next episode's reset


class BlowsUp(gym.Wrapper):
    """Physics that goes unstable at the first step."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return np.full_like(obs, np.nan), reward, terminated, truncated, info


def test_a_non_finite_observation_ends_the_episode_and_is_never_published():
    params = SimParameters.defaults(mode="lockstep")
    loop = make_loop(env=BlowsUp(make_sim_env(params)), mode="lockstep")
    loop.start()
    loop.tick()
    record = last(loop)
    assert record.truncated and not record.terminated and np.all(record.observation == 0.0)
    assert loop.stats.non_finite_observations == 1 and len(loop.stats.episode_returns) == 1
    loop.tick()
    assert last(loop).episode == 1


class TakesTime(gym.Wrapper):
    """Physics that takes `step_s` of the loop's clock per step."""

    def __init__(self, env, clock: HandClock, step_s: float):
        super().__init__(env)
        self.clock, self.step_s = clock, step_s

    def step(self, action):
        self.clock.now += self.step_s
        return self.env.step(action)


def test_the_tick_profile_times_each_physics_step_and_each_observation_sent():
    """physics_us: env.step alone, once per step; publish_us: composing and sending, once per
    observation (the resets' too): 3 steps, a reset and a step give 4 and 6."""
    params = SimParameters.defaults(mode="lockstep", max_episode_steps=3)
    clock = HandClock()
    output = KeptRecords(clock)
    output.publish_s = 0.002
    loop = SimLoop(TakesTime(make_sim_env(params), clock, 0.004), params, output, logging.getLogger(__name__), clock)
    loop.start()
    for _ in range(5):
        answer(loop, [0.5])
        loop.tick()
    counts = loop.statistics()
    assert [r.step for r in output.records] == [0, 1, 2, 3, 0, 1]
    assert counts["physics_us"]["count"] == 4 and counts["publish_us"]["count"] == 6
    for part, each_us in (("physics_us", 4000), ("publish_us", 2000)):
        assert [counts[part][q] for q in ("p50", "max")] == pytest.approx([each_us, each_us]), part


def test_done_after_max_steps():
    loop = make_loop(mode="lockstep", max_steps=2)
    loop.start()
    loop.tick()
    assert not loop.done()
    loop.tick()
    assert loop.done() and loop.statistics()["steps"] == 2


def test_the_loop_says_when_its_policy_stops_answering_and_when_it_answers_again(caplog):
    """Two misses in a row are a hiccup and say nothing; the third says the policy is gone, once,
    with where it began; 10 s on, one reminder; the next applied answer says it is back."""
    caplog.set_level(logging.INFO, logger=__name__)
    loop = make_loop(env_id="Pendulum-v1", mode="realtime", rate_hz=10.0, fallback="zero")
    loop.start()

    def tick(answered: bool) -> list[str]:
        caplog.clear()
        if answered:
            answer(loop, [0.5])
        loop.clock.now += 0.25
        loop.tick()
        return [r.getMessage() for r in caplog.records]

    assert tick(True) == [] and tick(False) == [] and tick(False) == [] and tick(True) == []
    assert tick(False) == [] and tick(False) == []  # from 1.25 s on, at step 4
    assert tick(False) == ["no answer from the policy for 3 ticks in a row, since episode 0 step 4: "
                           "applying the 'zero' fallback until it answers"]
    said = [line for _ in range(40) for line in tick(False)]
    assert said == ["still no answer from the policy: 43 ticks missed in 10.5 s"]
    assert tick(True) == ["the policy answers again, after 43 missed ticks (10.8 s)"]
    assert tick(False) == [] and loop.stats.misses == 46
