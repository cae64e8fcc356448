"""sim_node's live parameters change what the loop runs, from the tick after they are set: a
lockstep Pendulum loop goes through drop_rate 1 (every answer dropped, the hold applied),
fallback zero, drop_rate 0 with inject_delay_ms 50 (one whole Pendulum step), and obs_noise 0.2,
each set through the parameter services while it runs. Where each change took effect is found
in what the sim published, and the physics replayed in-process with the changes at those steps
must be what it published. A live action_timeout decides which of a slow policy's answers
are in time. The changes are asserted by what they did, not by reading them back."""

from __future__ import annotations

import re
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from ddpg_ros_msgs.msg import Action, Observation

from ddpg_ros.perturbation import Perturbation, PerturbedEnv
from helpers.ros_testing import Parameters, make_checkpoint, read_json

pytestmark = pytest.mark.timeout(180)
PHASE = 40  # observations each setting runs for, at least
EXACT = 1e-4  # float32 observations against the float64 replay


def replayed(published: list, answers: dict, zero_from: int, delay_from: int):
    """The clean observations of Pendulum-v1 from reset(seed=0) (later resets unseeded, as sim_node
    does), one by one, with, at each step, the answer to the observation before, or the fallback
    where the observation it led to is flagged: the last applied action, or zero from index
    `zero_from`; inject_delay_ms 50 from index `delay_from` on."""
    env = PerturbedEnv(gym.make("Pendulum-v1"), Perturbation(), np.ones(3), seed=0)
    applied = np.zeros(1)
    for i, m in enumerate(published):
        if m.step == 0:
            yield env.reset(seed=0 if m.episode == 0 else None)[0]
            continue
        if i == delay_from:
            env.set(Perturbation(action_delay_ms=50.0))
        before = published[i - 1]
        if not m.fallback_action:
            applied = np.asarray(answers[before.episode, before.step], dtype=np.float64)
        elif i >= zero_from:
            applied = np.zeros(1)
        yield env.step(applied)[0]


def stamped_after(observations: list, t_ns: int) -> int:
    """How many of the last observations received (in the order sent) are stamped after `t_ns`."""
    count = 0
    for _, m in reversed(observations):
        if m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec <= t_ns:
            break
        count += 1
    return count


def held_for(published: list, answers: dict, zero_from: int, delay_from: int) -> int:
    """How many of the published observations the replay gives (the index of the first it does not)."""
    for i, clean in enumerate(replayed(published, answers, zero_from, delay_from)):
        if np.abs(np.asarray(published[i].observation) - clean).max() >= EXACT:
            return i
    return len(published)


def run_phases(probe, params: Parameters, observations: list) -> None:
    """Each setting of the module's docstring in turn, for PHASE observations published after it."""
    for change in ({}, {"drop_rate": 1.0}, {"fallback": "zero"}, {"drop_rate": 0.0, "inject_delay_ms": 50.0},
                   {"obs_noise": 0.2}):
        assert not change or all(r.successful for r in params.set(**change)), change
        # Stamped (wall clock) after the answer came, so published once the change was applied:
        # counting what arrived instead takes the ones still in flight, 2600 a second, and a
        # phase can come out 3 observations short.
        answered_ns = time.time_ns()
        probe.spin_until(lambda: stamped_after(observations, answered_ns) >= PHASE, 60,
                         f"{PHASE} observations after {change}")


def test_live_perturbations_change_the_loop_from_the_next_tick(tmp_path, ros):
    ckpt = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    probe = ros.probe()
    observations = probe.record(Observation, "observation")
    actions = probe.record(Action, "action")
    policy = ros.node("policy_node", {"checkpoint": str(ckpt)})
    probe.spin_until(lambda: probe.matched_publishers("action") > 0, 30, "policy_node")
    sim = ros.node("sim_node", {"env_id": "Pendulum-v1", "mode": "lockstep", "action_timeout": 5.0,
                                "min_subscribers": 2, "stats_file": str(tmp_path / "sim.json")})
    run_phases(probe, Parameters(probe, "/sim_node"), observations)
    assert sim.stop() == 0, sim.log()
    stats = read_json(tmp_path / "sim.json")
    probe.spin_until(lambda: len(observations) >= stats["steps"] + stats["episodes"], 10, "the last observations")

    def every_applied_answer_in() -> bool:
        keys = {(a.episode, a.step) for _, a in actions}
        return all((m.episode, m.step - 1) in keys for _, m in observations if m.step > 0 and not m.fallback_action)
    probe.spin_until(every_applied_answer_in, 10, "the answers the sim applied")
    assert policy.stop() == 0, policy.log()
    published = [m for _, m in observations]
    assert len(published) == stats["steps"] + stats["episodes"] and stats["deadline_misses"] == 0, stats
    answers = {(a.episode, a.step): a.action for _, a in actions}

    # drop_rate 1 then 0: the flagged steps are one run, each a dropped answer.
    stepped = [i for i, m in enumerate(published) if m.step > 0]
    flagged = [i for i in stepped if published[i].fallback_action]
    dropped_from, dropped_to = flagged[0], flagged[-1] + 1
    assert flagged == [i for i in stepped if dropped_from <= i < dropped_to] and len(flagged) == stats["dropped"]
    # fallback zero: the replay holds the last action up to one index inside the dropped run, and
    # zero from there; that index, and no other, gives the physics the sim published.
    undelayed = len(published)
    zero_from = [k for k in range(dropped_from + 1, dropped_to)
                 if held_for(published[:dropped_to], answers, k, undelayed) == dropped_to]
    assert len(zero_from) == 1, zero_from
    # inject_delay_ms: with the delay from one index on (where the drops ended, or later) the
    # replay holds the longest; without it, it parts from the sim soon after the drops end.
    held = {k: held_for(published, answers, zero_from[0], k) for k in range(dropped_to, len(published))}
    delay_from = max(held, key=held.get)
    noise_from = held[delay_from]
    assert held_for(published, answers, zero_from[0], undelayed) < noise_from - PHASE // 2, (delay_from, noise_from)
    # obs_noise 0.2: from there on every observation is the replay plus noise of that std.
    clean = np.array(list(replayed(published, answers, zero_from[0], delay_from)))
    noise = np.array([m.observation for m in published])[noise_from:] - clean[noise_from:]
    assert len(noise) >= PHASE and np.abs(noise).max(axis=1).min() > 0, len(noise)
    assert 0.14 < noise.std() < 0.26 and abs(noise.mean()) < 0.08, (noise.std(), noise.mean())


ANSWER_DELAY = 0.5  # s: the test's policy answers each observation this late


def test_live_action_timeout_decides_which_answers_are_in_time(tmp_path, ros):
    """Lockstep with a policy that answers every observation 0.5 s after it came: under
    action_timeout 5 s every step is the policy's; set to 0.05 s live, every step is the
    fallback's (flagged) and each late answer is refused; set back to 5 s, the policy's again.
    The flags are one run, and the refusals are exactly the steps the fallback drove."""
    probe = ros.probe()
    pub = probe.publisher(Action, "action")
    observations: list[Observation] = []
    pending: list[tuple[float, Action]] = []

    def on_observation(o: Observation):
        observations.append(o)
        if not (o.terminated or o.truncated):
            a = Action(header=o.header, episode=o.episode, step=o.step, action=[0.3])
            pending.append((time.monotonic() + ANSWER_DELAY, a))

    def answer_due():
        while pending and pending[0][0] <= time.monotonic():
            pub.publish(pending.pop(0)[1])

    probe.subscribe(Observation, "observation", on_observation)
    probe.node.create_timer(0.005, answer_due)
    sim = ros.node("sim_node", {"env_id": "Pendulum-v1", "mode": "lockstep", "action_timeout": 5.0,
                                "stats_file": str(tmp_path / "sim.json")})
    params = Parameters(probe, "/sim_node")
    for timeout, count in ((5.0, 4), (0.05, 20), (5.0, 4)):
        assert all(r.successful for r in params.set(action_timeout=timeout)), timeout
        seen = len(observations)
        probe.spin_until(lambda: len(observations) >= seen + count, 60, f"{count} steps at action_timeout {timeout}")
    assert sim.stop() == 0, sim.log()
    stats = read_json(tmp_path / "sim.json")
    flags = "".join("F" if o.fallback_action else "." for o in observations if o.step > 0)
    assert re.fullmatch(r"\.{4,}F{15,}\.{3,}", flags), flags
    assert stats["deadline_misses"] == flags.count("F"), stats
    assert sum(stats["rejected"].values()) == flags.count("F"), stats


def test_a_live_model_scale_is_taken_by_a_mujoco_sim_and_said_in_its_stats(tmp_path, ros):
    """The cart-pole task's sim takes mass_scale 2.0 and gain_scale 0.5 through the parameter
    services while it runs and its stats file says them (what they write, and 1.0 giving the
    model back to the byte, is test_sim_loop's); Pendulum's refusal is test_hostile_parameters'."""
    task = Path(__file__).resolve().parents[1] / "examples" / "cart_pole" / "task.yaml"
    sim = ros.node("sim_node", {"env_id": str(task), "rate_hz": 50.0, "wait_for_policy": False,
                                "stats_file": str(tmp_path / "sim.json")})
    params = Parameters(ros.probe(), "/sim_node")
    assert all(r.successful for r in params.set(mass_scale=2.0, gain_scale=0.5))
    assert params.get("mass_scale", "friction_scale", "gain_scale") == [2.0, 1.0, 0.5]
    assert sim.stop() == 0, sim.log()
    stats = read_json(tmp_path / "sim.json")
    assert stats["model_scale"] == {"mass_scale": 2.0, "friction_scale": 1.0, "gain_scale": 0.5} and stats["steps"] > 0
    assert stats["parameter_changes_refused"] == 0 and stats["randomize"] is None
