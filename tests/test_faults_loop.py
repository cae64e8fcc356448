"""Faults of the running loop, with real processes: a part is killed, a third node floods the
loop with bad actions, four loops share the machine. Each test asserts that the survivors
keep going and that nothing is lost; tolerances are those of a loaded 2-core machine
(behaviour only; latency figures belong to the `latency` tool and the CI gate)."""

from __future__ import annotations

import math
import re
import signal
from collections import Counter

import pytest
from ddpg_ros_msgs.msg import Action, Observation
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

from helpers.recording_support import read_with_mcap, wait_for_log
from helpers.ros_testing import assert_replayed, make_checkpoint, read_json

pytestmark = pytest.mark.timeout(180)
GONE = "no answer from the policy for 3 ticks in a row"  # what sim_node logs (sim_node/policy_watch.py)
BACK = "the policy answers again, after"


def stamp_ns(m) -> int:
    return m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec


def assert_contiguous(keys: list[tuple[int, int]]) -> None:
    """(episode, step) in order with no step missing: each episode 0..n, episodes one after another."""
    assert keys and keys[0][1] == 0, keys[:3]
    for (e0, s0), (e1, s1) in zip(keys, keys[1:]):
        assert (e1, s1) == (e0, s0 + 1) or (e1 == e0 + 1 and s1 == 0), f"gap between {(e0, s0)} and {(e1, s1)}"


def test_policy_killed_sim_falls_back_keeps_publishing_and_recovers(tmp_path, ros):
    """SIGKILL policy_node mid-run: the sim says the policy is gone, every tick still steps (the
    fallback) and publishes, flagged; a new policy_node takes over and the sim says so; the
    recorder's bag has every observation, no gap, and the counts add up exactly."""
    ckpt = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    probe = ros.probe()
    observations = probe.record(Observation, "observation")
    actions = probe.record(Action, "action")
    sim = ros.node("sim_node", {
        "env_id": "Pendulum-v1", "mode": "realtime", "rate_hz": 100.0, "fallback": "hold",
        "stats_file": str(tmp_path / "sim.json")})
    recorder = ros.node("recorder", {"output": str(tmp_path / "bag"),
                                     "stats_file": str(tmp_path / "recorder.json")})
    wait_for_log(recorder, "observation: publisher matched", 60)
    first = ros.node("policy_node", {"checkpoint": str(ckpt)})
    probe.spin_until(lambda: len(actions) >= 100, 60, "100 answers of the first policy")
    first.proc.send_signal(signal.SIGKILL)
    assert first.wait(10) == -signal.SIGKILL
    probe.spin_until(lambda: GONE in sim.log(), 30, "the sim saying its policy is gone")
    seen = len(observations)
    probe.spin_until(lambda: len(observations) >= seen + 50, 60, "50 more observations without a policy")
    second = ros.node("policy_node", {"checkpoint": str(ckpt), "stats_file": str(tmp_path / "policy2.json")})
    probe.spin_until(lambda: BACK in sim.log(), 60, "the sim saying its policy is back")
    answers = len(actions)
    probe.spin_until(lambda: len(actions) >= answers + 100, 60, "100 more answers of the second policy")
    assert sim.stop() == 0, sim.log()
    second.stop()
    assert recorder.stop() == 0, recorder.log()
    stats = read_json(tmp_path / "sim.json")
    assert stats["non_finite_observations"] == 0 and read_json(tmp_path / "policy2.json")["answered"] >= 100
    assert_the_bag_holds_the_outage(read_with_mcap(tmp_path / "bag"), stats, sim.log())


def assert_the_bag_holds_the_outage(bag: dict, stats: dict, log: str) -> None:
    """Every observation the sim published, no gap across the outage, each action on the stamp
    of the observation it answers, and each spell of fallback steps the sim logged flagged so."""
    assert "__errors__" not in bag, bag.get("__errors__")
    keys = [(m.episode, m.step) for _, m in bag["/observation"]]
    assert_contiguous(keys)
    assert len(keys) == stats["steps"] + stats["episodes"]
    by_key = {(m.episode, m.step): stamp_ns(m) for _, m in bag["/observation"]}
    assert all(by_key.get((a.episode, a.step)) == stamp_ns(a) for _, a in bag["/action"])
    # Each miss marks the observation it led to, so a trainer knows which steps the fallback drove.
    flagged = {(m.episode, m.step): m.fallback_action for _, m in bag["/observation"]}
    assert sum(flagged.values()) == stats["deadline_misses"], stats
    # Each spell the sim said began at (episode, step) and ended after n missed ticks is that in the
    # bag: the n steps from there were the fallback's, the next one the policy's. One spell is the
    # outage, of 50 ticks at least; a loaded machine may add shorter ones (the second policy
    # stalling 0.3 s after it took over), and one may still be open when the sim stops.
    spells = [(int(e), int(s)) for e, s in re.findall(GONE + r", since episode (\d+) step (\d+)", log)]
    missed = [int(n) for n in re.findall(BACK + r" (\d+) missed ticks", log)]
    assert len(missed) <= len(spells) <= len(missed) + 1 and max(missed) >= 50, log[-3000:]
    for start, n in zip(spells, missed):
        stepped = [key for key in keys[keys.index(start) + 1:] if key[1] > 0][:n + 1]  # resets apply no action
        assert [flagged[key] for key in stepped] == [True] * n + [False], (start, n)


def policy_statuses(diags: list, level=None) -> list[DiagnosticStatus]:
    out = []
    for _, d in diags:
        for s in d.status:
            if s.name.endswith(": policy") and (level is None or s.level == level):
                out.append(s)
    return out


def test_sim_killed_policy_keeps_running_and_reports_stale_input(tmp_path, ros):
    ckpt = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    probe = ros.probe()
    actions = probe.record(Action, "action")
    diags = probe.record(DiagnosticArray, "/diagnostics")
    sim_params = {"env_id": "Pendulum-v1", "mode": "realtime", "rate_hz": 100.0}
    policy = ros.node("policy_node", {
        "checkpoint": str(ckpt), "stale_after": 0.5, "diagnostics_period": 0.25,
        "stats_file": str(tmp_path / "policy.json")})
    sim = ros.node("sim_node", sim_params)
    probe.spin_until(lambda: len(actions) >= 100, 60, "100 answers")
    sim.proc.send_signal(signal.SIGKILL)
    assert sim.wait(10) == -signal.SIGKILL
    probe.spin_until(lambda: policy_statuses(diags, DiagnosticStatus.WARN), 15, "a stale-input WARN")
    warn = policy_statuses(diags, DiagnosticStatus.WARN)[0]
    assert "stale input" in warn.message, warn.message
    values = {kv.key: kv.value for kv in warn.values}
    assert float(values["seconds_since_observation"]) > 0.5
    probe.spin_for(1.0)
    assert policy.proc.poll() is None, policy.log()  # still running, still reporting
    assert policy_statuses(diags[-3:], DiagnosticStatus.WARN)
    # A new sim: the same policy answers again and the warning clears.
    n = len(actions)
    n_diags = len(diags)
    sim2 = ros.node("sim_node", sim_params)
    probe.spin_until(lambda: len(actions) >= n + 100, 60, "answers to the new sim")
    probe.spin_until(lambda: policy_statuses(diags[n_diags:], DiagnosticStatus.OK), 10, "an OK status again")
    sim2.stop()
    assert policy.stop() == 0, policy.log()
    stats = read_json(tmp_path / "policy.json")
    assert stats["stale_episodes"] >= 1 and "stale input" in policy.log()


def bad_actions(obs: Observation, i: int, act_dim: int) -> Action:
    """The i-th message of the flood: a different defect each time, aimed at the current step."""
    a = Action()
    a.header = obs.header
    a.episode, a.step = obs.episode, obs.step
    kind = i % 5
    if kind == 0:
        a.action = [0.1] * (act_dim + 2)                    # wrong length
    elif kind == 1:
        a.action = [math.nan] * act_dim                     # non-finite
    elif kind == 2:
        a.action, a.step = [0.0] * act_dim, obs.step + 500  # a step never published
    elif kind == 3:
        a.action = [0.0] * act_dim
        a.step = max(0, obs.step - 5)                       # stale
        if a.step == obs.step:
            a.episode += 7                                  # (step 0: another episode instead)
    else:
        a.action = [math.inf] + [0.0] * (act_dim - 1)       # non-finite
    return a


FLOOD = 3000  # bad actions, ten per 10 ms: ~1000 per second against a 100 Hz loop


def test_flood_of_malformed_actions_is_rejected_and_counted_and_never_applied(tmp_path, ros):
    """A third node sends ~1000 bad actions per second while the real policy answers. Each
    step is still driven by the policy's answer or by the counted, flagged fallback, never by
    a bad action; each reason is counted, never more often than it was sent. (How many reach
    the sim's 100-deep queue, and the rate held, depend on the machine: the latency gate's.)"""
    act_dim = 6
    ckpt = make_checkpoint(tmp_path / "actor.safetensors", "HalfCheetah-v5")
    probe = ros.probe()
    observations = probe.record(Observation, "observation")
    actions = probe.record(Action, "action")  # the policy's, and the flood's own
    policy = ros.node("policy_node", {"checkpoint": str(ckpt),
                                      "stats_file": str(tmp_path / "policy.json")})
    # Every answer of the policy is needed for the replay: the probe is matched with its publisher
    # before the sim starts (on a loaded machine the graph shows it well before that). The flood
    # comes from a node of its own, which the sim does not take for a policy: it reads nothing.
    probe.spin_until(lambda: probe.matched_publishers("action") > 0, 60, "policy_node's action publisher")
    pub = ros.probe(name="flood").publisher(Action, "action")
    # min_subscribers 2: the sim waits for policy_node's reader and the probe's.
    sim = ros.node("sim_node", {
        "env_id": "HalfCheetah-v5", "mode": "realtime", "rate_hz": 100.0, "min_subscribers": 2,
        "max_steps": 800, "stats_file": str(tmp_path / "sim.json")})
    sent = Counter()
    probe.spin_until(lambda: len(observations) >= 100, 60, "the loop running")
    for i in range(FLOOD):
        pub.publish(bad_actions(observations[-1][1], i, act_dim))
        sent[i % 5] += 1
        if i % 10 == 9:
            probe.executor.spin_once(timeout_sec=0.01)  # and new observations
    probe.spin_until(lambda: sim.proc.poll() is not None, 60, "sim_node to finish its steps")
    probe.spin_for(0.5)
    assert sim.wait(5) == 0, sim.log()
    assert policy.stop() == 0, policy.log()
    stats = read_json(tmp_path / "sim.json")
    rejected = stats["rejected"]
    # Each reason seen, and never counted more often than sent (stale: the policy, skipping to
    # the newest observation under load, may add its own).
    assert 0 < rejected.get("wrong_length", 0) <= sent[0], (rejected, sent)
    assert 0 < rejected.get("non_finite", 0) <= sent[1] + sent[4], (rejected, sent)
    assert 0 < rejected.get("unknown_step", 0) <= sent[2], (rejected, sent)
    assert rejected.get("stale", 0) > 0, rejected
    # Every step accounted for: an answer, or the fallback counted as a miss and flagged.
    assert len(observations) == stats["steps"] + stats["episodes"], (len(observations), stats)
    assert sum(m.fallback_action for _, m in observations) == stats["deadline_misses"], stats
    assert stats["steps"] - stats["deadline_misses"] > 0  # the policy's answers got through
    assert stats["non_finite_observations"] == 0
    assert "non_finite" in sim.log()  # logged (throttled), not only counted
    check_physics_saw_only_the_policy(observations, actions, "HalfCheetah-v5", act_dim)


def check_physics_saw_only_the_policy(observations: list, actions: list, env_id: str, act_dim: int) -> None:
    """Replayed from reset with the policy's answers (policy_version set: the flood's have none)
    where the next observation is not flagged, and the held action where it is, the physics
    gives the observations the sim published: no bad action was ever stepped with (a NaN one
    would have zeroed the controls, a stale or unknown one applied zeros)."""
    episode = [m for _, m in observations if m.episode == 0]
    answers = {(a.episode, a.step): a.action for _, a in actions if a.policy_version > 0}
    applied = [None if nxt.fallback_action else answers[(0, obs.step)] for obs, nxt in zip(episode, episode[1:])]
    assert_replayed(env_id, episode, applied)


def loop_counts(diags: list) -> dict[str, list[tuple[float, int, int]]]:
    """Per sim namespace, from its /diagnostics: (received at, ticks, deadline misses) so far."""
    out: dict[str, list] = {}
    for t, d in diags:
        for s in d.status:
            if s.name.endswith("/sim_node: loop"):
                values = {kv.key: kv.value for kv in s.values}
                out.setdefault(s.name[:-len("/sim_node: loop")], []).append(
                    (t, int(values["ticks"]), int(values["deadline_misses"])))
    return out


def test_four_namespaced_loops_share_the_machine_without_cross_talk(tmp_path, ros):
    """Four loops at once, each until it has ticked 500 times: every loop runs its own env,
    nobody answers another loop's steps or sends another loop's sizes, and each sim's applied
    answers came from its own policy. (Misses and rate on a shared machine are the latency
    gate's figures, not this test's.)"""
    loops = {"/r1": "Pendulum-v1", "/r2": "MountainCarContinuous-v0", "/r3": "HalfCheetah-v5", "/r4": "Hopper-v5"}
    probe = ros.probe()
    diags = probe.record(DiagnosticArray, "/diagnostics")
    policies, sims = [], []

    def all_ticked(n: int) -> bool:
        counts = loop_counts(diags)
        return set(counts) == set(loops) and all(series[-1][1] >= n for series in counts.values())

    for ns, env_id in loops.items():
        d = tmp_path / ns.strip("/")
        d.mkdir()
        ckpt = make_checkpoint(d / "actor.safetensors", env_id)
        policies.append(ros.node("policy_node", {"checkpoint": str(ckpt), "stats_file": str(d / "policy.json")},
                                 namespace=ns, folder=d))
        sims.append(ros.node("sim_node", {
            "env_id": env_id, "mode": "realtime", "rate_hz": 50.0, "diagnostics_period": 0.5,
            "stats_file": str(d / "sim.json")}, namespace=ns, folder=d))
    probe.spin_until(lambda: all_ticked(500), 150, "all four loops at 500 ticks")
    for node in policies + sims:
        assert node.proc.poll() is None, node.log()[-2000:]
    codes = [p.stop() for p in sims + policies]
    assert codes == [0] * len(codes)
    for ns, env_id in loops.items():
        d = tmp_path / ns.strip("/")
        sim, policy = read_json(d / "sim.json"), read_json(d / "policy.json")
        assert sim["env_id"] == env_id and sim["ticks"] >= 500, sim
        # No cross-talk: nobody answered another loop's steps or sent other sizes.
        assert not any(sim["rejected"].get(r) for r in ("unknown_step", "stamp_mismatch", "wrong_length")), sim
        assert not policy["skipped"].get("wrong_size"), policy
        # Every step the sim did not drive by its fallback was this policy's answer.
        assert policy["answered"] >= sim["steps"] - sim["deadline_misses"], (ns, sim, policy)
