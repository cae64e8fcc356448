"""sim_node and policy_node as real processes: both modes, the rate, namespaces, joint_states."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from ddpg_ros_msgs.msg import Action, Observation
from sensor_msgs.msg import JointState

from ddpg_ros.ddpg.checkpoint import load_policy
from helpers.recording_support import wait_for_log
from helpers.ros_testing import RosProcesses, make_checkpoint, read_json

pytestmark = pytest.mark.timeout(180)


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def check_pairs(observations: list, actions: list, env_id: str, unanswered_allowed: int = 0) -> int:
    """Every action echoes the (episode, step, stamp) of an observation, at most one per step, and
    all but `unanswered_allowed` answerable observations got one."""
    obs = {(m.episode, m.step): m for _, m in observations}
    # The probe is an outside observer that may match the sim a moment after the policy
    # did; answers to observations from before its first one are not checkable here.
    first = min(obs)
    acts: dict = {}
    for _, a in actions:
        key = (a.episode, a.step)
        assert key not in acts, f"two actions answer episode {a.episode} step {a.step}"
        if key >= first:
            acts[key] = a
    for key, a in acts.items():
        assert key in obs, f"action for {key} answers no observation"
        assert stamp_ns(a) == stamp_ns(obs[key]), f"action for {key} does not echo the stamp"
        assert a.header.frame_id == env_id
    answerable = [k for k, m in obs.items() if not (m.terminated or m.truncated)]
    missing = [k for k in answerable if k not in acts]
    assert len(missing) <= unanswered_allowed, f"{len(missing)} observations got no action, first {missing[:5]}"
    return len(acts)


def run_loop(ros: RosProcesses, tmp_path, env_id: str, mode: str, steps: int, extra_sim: dict | None = None,
             namespace: str = ""):
    ckpt = make_checkpoint(tmp_path / "actor.safetensors", env_id)
    probe = ros.probe(namespace)
    observations = probe.record(Observation, "observation")
    actions = probe.record(Action, "action")
    joints = probe.record(JointState, "joint_states")
    policy = ros.node("policy_node", {"checkpoint": str(ckpt), "stats_file": str(tmp_path / "policy.json")},
                      namespace=namespace or None)
    # The probe must be matched with the policy's publisher before the sim starts, or it misses
    # the first answers.
    probe.spin_until(lambda: probe.matched_publishers("action") > 0, 30, "policy_node")
    # min_subscribers 2: the sim starts once both the policy and the probe are matched.
    sim_params = {"env_id": env_id, "mode": mode, "max_steps": steps, "max_episode_steps": 200,
                  "min_subscribers": 2,
                  "stats_file": str(tmp_path / "sim.json"), **(extra_sim or {})}
    sim = ros.node("sim_node", sim_params, namespace=namespace or None)
    probe.spin_until(lambda: sim.proc.poll() is not None, 150, "sim_node to finish its steps")
    probe.spin_for(0.3)  # the last answers in flight
    assert sim.wait(5) == 0, sim.log()
    assert policy.stop() == 0, policy.log()
    return read_json(tmp_path / "sim.json"), read_json(tmp_path / "policy.json"), observations, actions, joints


def test_sim_waits_for_a_node_that_reads_and_answers_not_for_the_counts(tmp_path, ros):
    """A recorder-like listener and a node that only publishes actions meet the subscriber and
    publisher counts, yet no policy reads and answers: the sim must not step. Once policy_node
    is there it starts, and the policy gets its observations from the first one on."""
    ckpt = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    listener = ros.probe(name="listener")
    observations = listener.record(Observation, "observation")
    talker = ros.probe(name="talker")
    talker.publisher(Action, "action")
    # A long action_timeout: a step misses only if its observation never reached the policy.
    sim = ros.node("sim_node", {"env_id": "Pendulum-v1", "mode": "lockstep", "max_steps": 50,
                                "action_timeout": 5.0, "stats_file": str(tmp_path / "sim.json")})
    listener.spin_until(lambda: listener.node.count_publishers("observation") > 0
                        and talker.node.count_subscribers("action") > 0, 60, "sim_node")
    listener.spin_for(3.0)
    assert not observations, "the sim stepped without a policy"
    assert sim.proc.poll() is None, sim.log()
    policy = ros.node("policy_node", {"checkpoint": str(ckpt),
                                      "stats_file": str(tmp_path / "policy.json")})
    listener.spin_until(lambda: sim.proc.poll() is not None, 120, "sim_node to finish its steps")
    assert sim.wait(5) == 0, sim.log()
    assert policy.stop() == 0, policy.log()
    assert "waiting for a policy: a node that subscribes to '/observation' and publishes '/action'" in sim.log()
    stats = read_json(tmp_path / "sim.json")
    assert stats["steps"] == 50 and stats["deadline_misses"] == 0, stats
    assert read_json(tmp_path / "policy.json")["answered"] >= 50


def check_every_step_accounted_for(sim: dict, observations: list, actions: list) -> None:
    """The outside subscriber (reliable, matched before the start) got every observation, and
    each step was driven either by its answer (one the policy sent for the observation before)
    or by the fallback, which the sim counted as a miss and flagged on the observation it led
    to. A loaded machine changes how many misses, never this."""
    assert len(observations) == sim["steps"] + sim["episodes"], (len(observations), sim)
    flagged = sum(m.fallback_action for _, m in observations)
    assert flagged == sim["deadline_misses"], (flagged, sim)
    answered = {(a.episode, a.step) for _, a in actions}
    driven_by_an_answer = [(m.episode, m.step - 1) for _, m in observations if m.step > 0 and not m.fallback_action]
    assert len(driven_by_an_answer) == sim["steps"] - sim["deadline_misses"]
    unanswered = [key for key in driven_by_an_answer if key not in answered]
    assert not unanswered, f"steps driven by no answer the policy sent: {unanswered[:5]}"


def every_observation_answered(observations: list, actions: list) -> bool:
    answered = {(a.episode, a.step) for _, a in actions}
    return all((m.episode, m.step) in answered for _, m in observations if not (m.terminated or m.truncated))


def test_lockstep_runs_500_steps_with_matching_actions(tmp_path, ros):
    """Lockstep with a 5 s action_timeout, which no load reaches: every step is answered in time,
    and by the actor's own action for its observation (no exploration)."""
    sim, policy, observations, actions, joints = run_loop(ros, tmp_path, "HalfCheetah-v5", "lockstep", 520,
                                                          {"action_timeout": 5.0})
    assert sim["steps"] == 520 and sim["deadline_misses"] == 0, sim
    assert sim["episodes"] >= 3  # 200-step episodes: resets are crossed
    check_every_step_accounted_for(sim, observations, actions)
    check_pairs(observations, actions, "HalfCheetah-v5")
    assert not sim["rejected"], sim
    assert policy["answered"] >= sim["steps"] and policy["policy_version"] == 1
    actor, _ = load_policy(tmp_path / "actor.safetensors")
    observed = {(m.episode, m.step): m.observation for _, m in observations}
    with torch.no_grad():  # HalfCheetah's bounds are -1..1: the actor's output is the action
        expected = actor(torch.tensor(np.array([observed[a.episode, a.step] for _, a in actions]))).numpy()
    assert np.abs(np.array([a.action for _, a in actions]) - expected).max() < 1e-6
    assert policy["skipped"].get("wrong_size", 0) == 0
    # joint_states: MuJoCo's joint names with qpos and qvel, one message per observation.
    assert len(joints) == len(observations)
    names = joints[-1][1].name
    assert "bthigh" in names and "ffoot" in names and len(names) == 9
    assert len(joints[-1][1].position) == len(joints[-1][1].velocity) == 9
    assert all(np.all(np.isfinite(m.observation)) for _, m in observations)


def test_realtime_answers_or_counts_every_tick(tmp_path, ros):
    """Realtime at 100 Hz: the rate and the misses are the CI latency gate's figures
    (`latency --min-rate 0.95 --max-misses 20`); here, what holds at any load."""
    sim, policy, observations, actions, _ = run_loop(
        ros, tmp_path, "Hopper-v5", "realtime", 600, {"rate_hz": 100.0})
    assert sim["steps"] == 600 and sim["rate_hz"] == 100.0
    check_every_step_accounted_for(sim, observations, actions)
    # A policy that falls behind skips to the newest observation (depth-1 queue): each one
    # it skipped is a deadline miss at the sim, never a wrong answer.
    check_pairs(observations, actions, "Hopper-v5", unanswered_allowed=sim["deadline_misses"])


def test_two_namespaces_run_side_by_side_without_cross_talk(tmp_path, ros):
    loops = {"/robot1": "Pendulum-v1", "/robot2": "MountainCarContinuous-v0"}
    procs, probes, records = [], [], {}
    for ns, env_id in loops.items():
        d = tmp_path / ns.strip("/")
        d.mkdir()
        ckpt = make_checkpoint(d / "actor.safetensors", env_id)
        probe = ros.probe(ns)
        records[ns] = (probe.record(Observation, "observation"), probe.record(Action, "action"))
        probes.append(probe)
        procs.append(ros.node("policy_node", {"checkpoint": str(ckpt), "stats_file": str(d / "policy.json")},
                              namespace=ns, folder=d))
    for probe in probes:
        probe.spin_until(lambda: probe.matched_publishers("action") > 0, 30, "policy_node")
    sims = []
    for ns, env_id in loops.items():
        d = tmp_path / ns.strip("/")
        sims.append(ros.node("sim_node", {
            "env_id": env_id, "mode": "lockstep", "max_steps": 500, "min_subscribers": 2, "action_timeout": 5.0,
            "stats_file": str(d / "sim.json")}, namespace=ns, folder=d))
    procs += sims
    while any(s.proc.poll() is None for s in sims):
        for probe in probes:
            probe.spin_for(0.05)
    for probe, (observations, actions) in zip(probes, records.values()):
        probe.spin_until(lambda: every_observation_answered(observations, actions), 10, "the last answers")
    for s in sims:
        assert s.wait(5) == 0, s.log()
    codes = [p.stop() for p in procs]
    assert codes == [0] * len(codes)
    for ns, env_id in loops.items():
        d = tmp_path / ns.strip("/")
        sim, policy = read_json(d / "sim.json"), read_json(d / "policy.json")
        observations, actions = records[ns]
        assert {m.header.frame_id for _, m in observations} == {env_id}
        # Two lockstep loops saturate both cores; action_timeout 5 s is beyond what that
        # delays an answer, so every step is its own loop's policy's, answered in time.
        check_every_step_accounted_for(sim, observations, actions)
        check_pairs(observations, actions, env_id)
        # Cross-talk would show as rejected answers (unknown steps, other stamps, wrong lengths)
        # and wrong-size observations.
        assert sim["deadline_misses"] == 0 and not sim["rejected"], sim
        assert sim["steps"] == 500 and sim["env_id"] == env_id
        assert not policy["skipped"].get("wrong_size"), policy


def test_simulated_time_on_clock_drives_the_stamps(tmp_path, ros):
    from rosgraph_msgs.msg import Clock

    ckpt = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    probe = ros.probe()
    observations = probe.record(Observation, "observation")
    clock = probe.record(Clock, "/clock")
    # The policy follows /clock, so the age of an observation is measured in simulated time.
    policy = ros.node("policy_node", {"checkpoint": str(ckpt), "use_sim_time": True,
                                      "stats_file": str(tmp_path / "policy.json")})
    probe.spin_until(lambda: probe.node.count_publishers("action") > 0, 30, "policy_node")
    sim = ros.node("sim_node", {
        "env_id": "Pendulum-v1", "mode": "lockstep", "publish_clock": True, "max_steps": 150,
        "min_subscribers": 2, "action_timeout": 5.0,
        "max_episode_steps": 100, "stats_file": str(tmp_path / "sim.json")})
    probe.spin_until(lambda: sim.proc.poll() is not None, 90, "sim_node to finish")
    probe.spin_for(0.3)
    assert sim.wait(5) == 0, sim.log()
    assert policy.stop() == 0, policy.log()
    stats, pstats = read_json(tmp_path / "sim.json"), read_json(tmp_path / "policy.json")
    assert stats["deadline_misses"] == 0 and not pstats["skipped"].get("too_old"), (stats, pstats)
    stamps = [stamp_ns(m) for _, m in observations]
    # Pendulum's dt is 0.05 s: each step advances simulated time by it; a reset does not step.
    expected = [0 if m.step == 0 else 50_000_000 for _, m in observations[1:]]
    assert np.diff(stamps).tolist() == expected
    assert stats["episodes"] == 2
    clocks = {c.clock.sec * 1_000_000_000 + c.clock.nanosec for _, c in clock}
    assert set(stamps) <= clocks


def test_a_node_on_simulated_time_says_when_nothing_publishes_clock(tmp_path, ros):
    """use_sim_time:=true and no /clock: the node's time stays 0, its stamps 0 and no observation
    too old, which went unnoticed before; it says so once, and again when a clock appears."""
    from rosgraph_msgs.msg import Clock

    ckpt = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    policy = ros.node("policy_node", {"checkpoint": str(ckpt), "use_sim_time": True})
    wait_for_log(policy, "use_sim_time is true and nothing publishes /clock", 60)
    probe = ros.probe()
    probe.node.create_publisher(Clock, "/clock", 10)
    probe.spin_until(lambda: "/clock is published now" in policy.log(), 30, "policy_node seeing the clock")
    assert policy.log().count("nothing publishes /clock") == 1
    assert policy.stop() == 0, policy.log()


def test_injected_delay_noise_and_drops_are_what_the_loop_ran(tmp_path, ros):
    """sim_node's perturbation parameters: the published observations are the physics of the
    applied commands delayed by inject_delay_ms (replayed in-process by ddpg_ros.perturbation,
    itself checked against MuJoCo stepped by hand), plus noise of std obs_noise x
    obs_noise_scale per dimension; each dropped answer is flagged and the hold applied."""
    import gymnasium as gym

    from ddpg_ros.perturbation import Perturbation, PerturbedEnv

    scale = np.linspace(0.01, 0.17, 17)
    sim, _, observations, actions, _ = run_loop(ros, tmp_path, "HalfCheetah-v5", "lockstep", 0, {
        "max_episodes": 1, "max_episode_steps": 150, "inject_delay_ms": 70.0, "obs_noise": 0.5,
        "obs_noise_scale": scale.tolist(), "drop_rate": 0.3, "action_timeout": 5.0})
    published = [m for _, m in observations]
    assert sim["episode_returns"] == [pytest.approx(sum(m.reward for m in published), rel=1e-5)]
    assert [m.step for m in published] == list(range(151)) and sim["steps"] == 150
    answers = {a.step: a.action for _, a in actions}
    flagged = [m.fallback_action for m in published[1:]]
    assert sum(flagged) == sim["dropped"] + sim["deadline_misses"] and sim["dropped"] > 20, sim
    # Replay: each step applies its answer unless the observation it led to is flagged (hold).
    env = PerturbedEnv(gym.make("HalfCheetah-v5"), Perturbation(action_delay_ms=70.0), np.ones(17), seed=0)
    clean = [env.reset(seed=0)[0]]
    applied = np.zeros(6)
    for step, held in enumerate(flagged):
        applied = applied if held else np.asarray(answers[step], dtype=np.float64)
        clean.append(env.step(applied)[0])
    noise = (np.array([m.observation for m in published]) - np.array(clean)) / scale
    # 2567 draws: the std is known to +-0.007, the mean to +-0.01 (1 sigma); a replay 20 ms off gives 0.533
    assert abs(noise.std() - 0.5) < 0.02 and abs(noise.mean()) < 0.03, (noise.std(), noise.mean())
