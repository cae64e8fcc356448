"""Faults of the running loop, with real processes: a part is killed, a third node floods the
loop with bad actions, four loops share the machine. Each test asserts that the survivors
keep going and that nothing is lost; tolerances are those of a loaded 2-core machine
(behaviour only; latency figures belong to the `latency` tool and the CI gate)."""

from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest
from ddpg_ros_msgs.msg import Action, Observation
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

from ros_testing import new_domain
from recording_support import read_with_mcap, wait_for_log
from ros_testing import NodeProcess, Probe, make_checkpoint, read_json

pytestmark = pytest.mark.timeout(180)


def stamp_ns(m) -> int:
    return m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec


def assert_contiguous(keys: list[tuple[int, int]]) -> None:
    """(episode, step) in order with no step missing: each episode 0..n, episodes one after another."""
    assert keys and keys[0][1] == 0, keys[:3]
    for (e0, s0), (e1, s1) in zip(keys, keys[1:]):
        assert (e1, s1) == (e0, s0 + 1) or (e1 == e0 + 1 and s1 == 0), f"gap between {(e0, s0)} and {(e1, s1)}"


def test_policy_killed_sim_falls_back_keeps_publishing_and_recovers(tmp_path):
    """SIGKILL policy_node mid-run: every tick still steps (the fallback) and publishes; a new
    policy_node takes over; the recorder's bag has every observation, no gap."""
    domain = new_domain()
    ckpt = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    probe = Probe(domain)
    observations = probe.record(Observation, "observation")
    actions = probe.record(Action, "action")
    sim = NodeProcess("sim_node", domain, tmp_path, {
        "env_id": "Pendulum-v1", "mode": "realtime", "rate_hz": 100.0, "fallback": "hold",
        "stats_file": str(tmp_path / "sim.json")})
    recorder = NodeProcess("recorder", domain, tmp_path, {"output": str(tmp_path / "bag"),
                                                          "stats_file": str(tmp_path / "recorder.json")})
    first = second = None
    try:
        wait_for_log(recorder, "observation: publisher matched", 60)
        first = NodeProcess("policy_node", domain, tmp_path, {"checkpoint": str(ckpt)})
        probe.spin_until(lambda: len(actions) >= 100, 60, "100 answers of the first policy")
        first.proc.send_signal(signal.SIGKILL)
        assert first.wait(10) == -signal.SIGKILL
        killed_at = time.monotonic()
        probe.spin_for(2.0)
        outage = [(t, m) for t, m in observations if t > killed_at + 0.1]
        answers_in_outage = [m for t, m in actions if t > killed_at + 0.1]
        assert sim.proc.poll() is None, sim.log()
        # The sim kept its rate without a policy: ~190 observations in those 1.9 s.
        assert len(outage) >= 120, len(outage)
        gaps = np.diff([stamp_ns(m) for _, m in outage]) / 1e9
        assert gaps.max() < 0.25, gaps.max()
        assert not answers_in_outage
        n_before = len(actions)
        second = NodeProcess("policy_node", domain, tmp_path, {"checkpoint": str(ckpt),
                                                               "stats_file": str(tmp_path / "policy2.json")})
        probe.spin_until(lambda: len(actions) >= n_before + 100, 60, "100 answers of the second policy")
        assert sim.stop() == 0, sim.log()
    finally:
        for node in (sim, first, second):
            if node is not None:
                node.stop()
        recorder_code = recorder.stop()
        probe.close()
    assert recorder_code == 0, recorder.log()
    stats = read_json(tmp_path / "sim.json")
    # Each tick without an answer was a miss with the fallback applied, not a skipped step.
    assert stats["deadline_misses"] >= 150, stats
    assert stats["non_finite_observations"] == 0
    assert read_json(tmp_path / "policy2.json")["answered"] >= 100
    # The recorded bag: every observation the sim published, no gap across the outage.
    bag = read_with_mcap(tmp_path / "bag")
    assert "__errors__" not in bag, bag.get("__errors__")
    keys = [(m.episode, m.step) for _, m in bag["/observation"]]
    assert_contiguous(keys)
    assert len(keys) == stats["steps"] + stats["episodes"]
    by_key = {(m.episode, m.step): stamp_ns(m) for _, m in bag["/observation"]}
    assert all(by_key.get((a.episode, a.step)) == stamp_ns(a) for _, a in bag["/action"])
    # Each miss marks the observation it led to, so a trainer knows which steps the fallback drove.
    flagged = {(m.episode, m.step) for _, m in bag["/observation"] if m.fallback_action}
    assert len(flagged) == stats["deadline_misses"], (len(flagged), stats)
    assert {(m.episode, m.step) for _, m in outage if m.step > 0} <= flagged  # resets apply no action


def policy_statuses(diags: list, level=None) -> list[DiagnosticStatus]:
    out = []
    for _, d in diags:
        for s in d.status:
            if s.name.endswith(": policy") and (level is None or s.level == level):
                out.append(s)
    return out


def test_sim_killed_policy_keeps_running_and_reports_stale_input(tmp_path):
    domain = new_domain()
    ckpt = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    probe = Probe(domain)
    actions = probe.record(Action, "action")
    diags = probe.record(DiagnosticArray, "/diagnostics")
    sim_params = {"env_id": "Pendulum-v1", "mode": "realtime", "rate_hz": 100.0}
    policy = NodeProcess("policy_node", domain, tmp_path, {
        "checkpoint": str(ckpt), "stale_after": 0.5, "diagnostics_period": 0.25,
        "stats_file": str(tmp_path / "policy.json")})
    sim = NodeProcess("sim_node", domain, tmp_path, sim_params)
    sim2 = None
    try:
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
        sim2 = NodeProcess("sim_node", domain, tmp_path, sim_params)
        probe.spin_until(lambda: len(actions) >= n + 100, 60, "answers to the new sim")
        probe.spin_until(lambda: policy_statuses(diags[n_diags:], DiagnosticStatus.OK), 10, "an OK status again")
    finally:
        for node in (sim, sim2):
            if node is not None:
                node.stop()
        code = policy.stop()
        probe.close()
    assert code == 0, policy.log()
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


def test_flood_of_malformed_actions_sim_keeps_its_rate_rejects_and_counts(tmp_path):
    """A third node sends ~1000 bad actions per second while the real policy answers: the sim
    keeps its 100 Hz, applies the policy's answers, and rejects and counts every bad one."""
    domain = new_domain()
    act_dim = 6
    ckpt = make_checkpoint(tmp_path / "actor.safetensors", "HalfCheetah-v5")
    probe = Probe(domain)
    observations = probe.record(Observation, "observation")
    pub = probe.publisher(Action, "action")
    policy = NodeProcess("policy_node", domain, tmp_path, {"checkpoint": str(ckpt),
                                                           "stats_file": str(tmp_path / "policy.json")})
    # The probe reads observations and publishes actions, so it looks like a policy to the sim:
    # min_subscribers 2 makes the sim wait for policy_node's reader too (sim_node, which no
    # longer imports torch, is up long before policy_node is).
    sim = NodeProcess("sim_node", domain, tmp_path, {
        "env_id": "HalfCheetah-v5", "mode": "realtime", "rate_hz": 100.0, "min_subscribers": 2,
        "stats_file": str(tmp_path / "sim.json")})
    sent = 0
    try:
        probe.spin_until(lambda: len(observations) >= 100, 60, "the loop running")
        start, start_ns = time.monotonic(), time.time_ns()
        while time.monotonic() - start < 4.0:
            for _ in range(10):
                pub.publish(bad_actions(observations[-1][1], sent, act_dim))
                sent += 1
            probe.executor.spin_once(timeout_sec=0.01)  # ~1000 messages/s, and new observations
        flood_s, end_ns = time.monotonic() - start, time.time_ns()
        probe.spin_for(1.5)  # what is in flight arrives and is counted
        # Observations the sim stamped during the flood (the probe, busy flooding, reads them late).
        during = sum(start_ns <= stamp_ns(m) <= end_ns for _, m in observations)
        assert sim.stop() == 0, sim.log()
    finally:
        sim.stop()
        code = policy.stop()
        probe.close()
    assert code == 0, policy.log()
    stats = read_json(tmp_path / "sim.json")
    rejected = stats["rejected"]
    bad = sum(v for k, v in rejected.items() if k not in ("late", "terminal", "clamped"))
    assert sent >= 2000, sent
    # Every bad message that reached the sim is counted with its reason; on a reliable
    # transport with a 100-deep queue that is (nearly) all of them.
    assert bad >= 0.9 * sent, (bad, sent, rejected)
    for reason in ("wrong_length", "non_finite", "unknown_step", "stale"):
        assert rejected.get(reason, 0) > 0, rejected
    # The rate held during the flood (>= 90 % of 100 Hz) and the policy's answers got through.
    assert during >= 0.9 * 100 * flood_s, (during, flood_s)
    assert stats["achieved_rate_hz"] >= 95, stats
    # (The flood takes CPU from the loop on 2 cores: a few late answers are allowed.)
    assert stats["deadline_misses"] <= 0.1 * stats["ticks"], stats
    assert stats["non_finite_observations"] == 0
    assert "non_finite" in sim.log()  # logged (throttled), not only counted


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


def test_four_namespaced_loops_each_meet_their_deadline_at_50hz(tmp_path):
    """Four loops at once: while all four run, each answers at most 2 % of its ticks late, and
    none hears another. The deadline counts from the moment all four are running: before
    that, the later loops' processes are still starting (torch and MuJoCo imports on both
    cores), and on a loaded machine that is where the earlier loops' misses fall."""
    domain = new_domain()
    loops = {"/r1": "Pendulum-v1", "/r2": "MountainCarContinuous-v0", "/r3": "HalfCheetah-v5", "/r4": "Hopper-v5"}
    window_s = 10.0  # 500 ticks at 50 Hz
    probe = Probe(domain)
    diags = probe.record(DiagnosticArray, "/diagnostics")
    policies, sims = [], []
    try:
        for ns, env_id in loops.items():
            d = tmp_path / ns.strip("/")
            d.mkdir()
            ckpt = make_checkpoint(d / "actor.safetensors", env_id)
            policies.append(NodeProcess("policy_node", domain, d, {"checkpoint": str(ckpt),
                                        "stats_file": str(d / "policy.json")}, namespace=ns))
            sims.append(NodeProcess("sim_node", domain, d, {
                "env_id": env_id, "mode": "realtime", "rate_hz": 50.0,
                "stats_file": str(d / "sim.json")}, namespace=ns))
        probe.spin_until(lambda: set(loop_counts(diags)) == set(loops), 150, "all four loops reporting")
        all_running = time.monotonic()
        probe.spin_for(window_s + 1.0)
        for node in policies + sims:
            assert node.proc.poll() is None, node.log()[-2000:]
    finally:
        codes = [p.stop() for p in sims + policies]
        probe.close()
    assert codes == [0] * len(codes)
    for ns, series in loop_counts(diags).items():
        (_, ticks0, misses0), *_, (_, ticks1, misses1) = [c for c in series if c[0] > all_running]
        ticks, misses = ticks1 - ticks0, misses1 - misses0
        # The rate held and the deadline was met while all four ran (the series says when not).
        assert ticks >= 0.95 * 50 * (window_s - 1.0), (ns, series)
        assert misses <= 0.02 * ticks, (ns, f"{misses} misses in {ticks} ticks", series)
    for ns, env_id in loops.items():
        d = tmp_path / ns.strip("/")
        sim, policy = read_json(d / "sim.json"), read_json(d / "policy.json")
        assert sim["env_id"] == env_id and sim["steps"] >= 500, sim
        assert abs(sim["achieved_rate_hz"] - 50.0) < 2.5, (ns, sim)
        # No cross-talk: nobody answered another loop's steps or sent other sizes.
        assert not any(sim["rejected"].get(r) for r in ("unknown_step", "stamp_mismatch", "wrong_length")), sim
        assert not policy["skipped"].get("wrong_size"), policy
        assert policy["answered"] >= sim["steps"] - sim["deadline_misses"] - 5
