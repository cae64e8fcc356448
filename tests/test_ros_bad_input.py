"""Every bad input of the loop gets a counted reason, and the loop keeps running.

The test process plays the other side: it is the policy for sim_node, the sim for
policy_node, and sends what a broken peer would send.
"""

from __future__ import annotations

import math
import pickle
import re
import signal
import time

import numpy as np
import pytest
from ddpg_ros_msgs.msg import Action, Observation
from diagnostic_msgs.msg import DiagnosticArray
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from ddpg_ros.atomic import atomic_write_bytes
from ddpg_ros.ddpg.policy import Policy
from helpers.ros_testing import Probe, RosProcesses, assert_replayed, make_checkpoint, read_json

HOLD = None  # ros_testing.replay_physics: the sim's hold fallback repeats the last applied action

pytestmark = pytest.mark.timeout(120)

ACT_DIM = 6  # HalfCheetah-v5


def answer(obs: Observation, values, episode=None, step=None, stamp=None) -> Action:
    a = Action()
    a.header = stamp if stamp is not None else obs.header
    a.episode = obs.episode if episode is None else episode
    a.step = obs.step if step is None else step
    a.action = [float(v) for v in values]
    return a


GOOD_ACTION = 0.5
BAD_ANSWERS = {
    # step: (what the broken policy sends, the action the sim must apply; HOLD: the last one)
    1: (lambda o: answer(o, [0.1] * (ACT_DIM - 1)), HOLD),                    # wrong length
    2: (lambda o: answer(o, [math.nan] + [0.0] * (ACT_DIM - 1)), HOLD),       # NaN
    3: (lambda o: answer(o, [0.0] * (ACT_DIM - 1) + [math.inf]), HOLD),       # inf
    4: (lambda o: answer(o, [5.0] * ACT_DIM), [1.0] * ACT_DIM),               # clamped to the bounds
    5: (lambda o: answer(o, [0.0] * ACT_DIM, step=o.step - 3), HOLD),         # stale
    6: (lambda o: answer(o, [0.0] * ACT_DIM, step=o.step + 50), HOLD),        # unknown step
}


def test_sim_rejects_bad_actions_and_never_steps_with_them(tmp_path, ros):
    """Each bad answer after a good one (BAD_ANSWERS): the sim holds the good action (fallback:
    hold), which an in-test replay of the same physics sees. A NaN let through would not be
    invisible: MuJoCo zeroes every control when one is NaN, and zero is not the held 0.5."""
    probe = ros.probe()
    pub = probe.publisher(Action, "action")
    diags = probe.record(DiagnosticArray, "/diagnostics")
    observations: list[Observation] = []
    reset_at = 12

    def on_obs(o: Observation):
        observations.append(o)
        if o.episode == 0 and o.step in BAD_ANSWERS:
            pub.publish(BAD_ANSWERS[o.step][0](o))
        elif not (o.terminated or o.truncated):
            pub.publish(answer(o, [GOOD_ACTION] * ACT_DIM))

    probe.subscribe(Observation, "observation", on_obs)
    sim = ros.node("sim_node", {
        "env_id": "HalfCheetah-v5", "mode": "lockstep", "action_timeout": 0.2, "fallback": "hold",
        "diagnostics_period": 0.5, "stats_file": str(tmp_path / "sim.json")})
    probe.spin_until(lambda: any(o.step >= reset_at for o in observations), 60, f"step {reset_at}")
    response = probe.call(Trigger, "/sim_node/reset")
    assert response.success
    probe.spin_until(lambda: any(o.episode == 1 for o in observations), 10, "episode 1 after reset")
    probe.spin_until(lambda: any(o.episode == 1 and o.step >= 3 for o in observations), 10, "steps")
    probe.spin_for(1.2)  # one more diagnostics message
    assert sim.stop() == 0, sim.log()

    assert_episode0_stepped_only_good_actions(observations, reset_at)
    stats = read_json(tmp_path / "sim.json")
    rejected = stats["rejected"]
    # Exactly the scripted ones; besides them only 'late' may appear (a good answer after the
    # 0.2 s timeout on a loaded machine, or in flight across the reset).
    scripted = {k: v for k, v in rejected.items() if k != "late"}
    assert scripted == {"wrong_length": 1, "non_finite": 2, "clamped": 1, "stale": 1, "unknown_step": 1}, rejected
    assert stats["non_finite_observations"] == 0
    first = [o for o in observations if o.episode == 1 and o.step == 0]
    assert first and first[0].reward == 0.0
    log = sim.log()
    assert "wrong_length" in log and "non_finite" in log
    # /diagnostics carries the same counters.
    values = {kv.key: kv.value for _, d in diags[-1:] for s in d.status for kv in s.values}
    assert values.get("rejected_non_finite") == "2", values
    assert "latency_ms_p99" in values and "deadline_misses" in values


def assert_episode0_stepped_only_good_actions(observations: list, reset_at: int) -> None:
    """Episode 0 up to the reset, replayed in-test with the actions the sim should have applied:
    the held one after each BAD_ANSWERS entry that holds, the clamped one where it clamps."""
    episode0 = [o for o in observations if o.episode == 0][: reset_at + 1]
    assert [o.step for o in episode0] == list(range(reset_at + 1))
    # The steps the fallback made are flagged on the observation they led to: every scripted
    # hold, and any good answer a loaded machine delivered after the timeout.
    flagged = {o.step for o in episode0 if o.fallback_action}
    must_hold = {t + 1 for t, a in BAD_ANSWERS.items() if a[1] is HOLD}
    applied = [HOLD if t + 1 in flagged | must_hold else BAD_ANSWERS[t][1] if t in BAD_ANSWERS
               else [GOOD_ACTION] * ACT_DIM for t in range(reset_at)]
    expected_rewards = assert_replayed("HalfCheetah-v5", episode0, applied)
    assert np.allclose([o.reward for o in episode0], expected_rewards, atol=1e-4)
    assert must_hold <= flagged, flagged


def test_sim_counts_duplicate_late_and_foreign_answers_and_applies_only_the_first_valid(tmp_path, ros):
    """Realtime at 5 Hz (a 200 ms period, so answers sent back to back share a tick): a second
    answer to a step (duplicate), one with the right step but another stamp (not this sim's
    observation), and one for the previous step after its tick (late). The replay shows which
    action each step had: the first valid answer, or the held one where the step was flagged."""
    probe = ros.probe()
    pub = probe.publisher(Action, "action")
    observations: list[Observation] = []
    sent: dict[int, list[float]] = {}  # step: the first valid answer the probe sent

    def good(o: Observation) -> Action:
        values = [0.6 * math.sin(o.step + j) for j in range(ACT_DIM)]  # unlike its neighbours: a hold shows
        sent.setdefault(o.step, values)
        return answer(o, values)

    def on_obs(o: Observation):
        observations.append(o)
        if o.episode != 0 or o.truncated:
            return
        if o.step == 1:
            pub.publish(good(o))
            pub.publish(answer(o, [-0.9] * ACT_DIM))                # duplicate: must not replace the first
        elif o.step == 2:
            other = Header(frame_id=o.header.frame_id)  # the same step, one nanosecond later
            other.stamp.sec, other.stamp.nanosec = o.header.stamp.sec, (o.header.stamp.nanosec + 1) % 10**9
            pub.publish(answer(o, [0.9] * ACT_DIM, stamp=other))     # stamp_mismatch
        elif o.step == 3:
            pass                                                     # no answer: a miss
        elif o.step == 4:
            pub.publish(answer(observations[-2], [0.9] * ACT_DIM))   # step 3's answer, after its tick: late
            pub.publish(good(o))
        else:
            pub.publish(good(o))

    probe.subscribe(Observation, "observation", on_obs)
    sim = ros.node("sim_node", {
        "env_id": "HalfCheetah-v5", "mode": "realtime", "rate_hz": 5.0, "fallback": "hold", "max_steps": 10,
        "stats_file": str(tmp_path / "sim.json")})
    probe.spin_until(lambda: sim.proc.poll() is not None, 90, "sim_node's 10 steps")
    probe.spin_for(0.3)
    assert sim.stop() == 0, sim.log()
    stats = read_json(tmp_path / "sim.json")
    assert stats["rejected"] == {"duplicate": 1, "stamp_mismatch": 1, "late": 1}, stats
    assert [o.step for o in observations] == list(range(11))
    flagged = [o.step for o in observations if o.fallback_action]
    assert {3, 4} <= set(flagged) and len(flagged) == stats["deadline_misses"], (flagged, stats)
    applied = [HOLD if t + 1 in flagged else sent[t] for t in range(10)]
    assert_replayed("HalfCheetah-v5", observations, applied)


def obs_msg(probe: Probe, values, episode=0, step=0, age_s: float = 0.0, env_id="HalfCheetah-v5"):
    o = Observation()
    now = probe.node.get_clock().now().nanoseconds - int(age_s * 1e9)
    o.header.stamp.sec, o.header.stamp.nanosec = divmod(now, 1_000_000_000)
    o.header.frame_id = env_id
    o.episode, o.step = episode, step
    o.observation = [float(v) for v in values]
    return o


class PolicyHarness:
    """policy_node (from the `ros` fixture, which stops it) and a probe that plays its sim."""

    def __init__(self, ros: RosProcesses, tmp_path, params: dict | None = None):
        self.ckpt = make_checkpoint(tmp_path / "actor.safetensors", "HalfCheetah-v5", seed=1)
        self.probe = ros.probe()
        self.pub = self.probe.publisher(Observation, "observation")
        self.actions = self.probe.record(Action, "action")
        self.diagnostics = self.probe.record(DiagnosticArray, "/diagnostics")
        self.node = ros.node("policy_node", {
            "checkpoint": str(self.ckpt), "watch_period": 0.2, "diagnostics_period": 0.3,
            "stats_file": str(tmp_path / "policy.json"),
            **(params or {})})
        self.probe.spin_until(lambda: self.pub.get_subscription_count() > 0
                              and self.probe.node.count_publishers("action") > 0, 30, "policy_node")
        # Discovery is matched both ways only some time after the graph shows it: repeat a
        # warm-up observation (episode 99) until it is answered, so no test message is lost.
        deadline = time.monotonic() + 20
        while not any(a.episode == 99 for _, a in self.actions):
            assert time.monotonic() < deadline, "policy_node never answered\n" + self.node.log()
            self.pub.publish(obs_msg(self.probe, GOOD, episode=99))
            self.probe.spin_for(0.2)
        self.step = 0

    def refused(self) -> int:
        """The observations policy_node refused so far, as its newest /diagnostics counts them."""
        if not self.diagnostics:
            return 0
        values = self.diagnostics[-1][1].status[0].values
        return sum(int(kv.value) for kv in values if kv.key.startswith("skipped_"))

    def _answers(self, step: int) -> list[Action]:
        return [a for _, a in self.actions if (a.episode, a.step) == (0, step)]

    def ask(self, values, expect_answer: bool, **kw) -> Action | None:
        self.step += 1
        step = self.step
        refused_before = self.refused()
        msg = obs_msg(self.probe, values, step=step, **kw)
        self.pub.publish(msg)
        if expect_answer:
            self.probe.spin_until(lambda: self._answers(step), 10, f"answer to step {step}")
            a = self._answers(step)[0]
            assert (a.header.stamp.sec, a.header.stamp.nanosec) == (msg.header.stamp.sec, msg.header.stamp.nanosec)
            return a
        # Waited for as the refusal policy_node counts on /diagnostics: its observation queue
        # keeps the newest only, so a later message cannot tell that this one was handled.
        self.probe.spin_until(lambda: self.refused() > refused_before, 10, f"policy_node to refuse step {step}")
        assert not self._answers(step), f"observation step {step} should not be answered"
        return None


GOOD = [0.1] * 17


class Exploit:
    """Unpickled, it would create `marker`: the file must never appear."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def wait_for_log(h: "PolicyHarness", text: str, count: int = 1, timeout: float = 10.0) -> None:
    h.probe.spin_until(lambda: h.node.log().count(text) >= count, timeout, f"{text!r} in the log")


def test_policy_refuses_bad_observations_and_survives_bad_checkpoints(tmp_path, ros):
    h = PolicyHarness(ros, tmp_path)
    first = h.ask(GOOD, True)
    assert first.policy_version == 1 and not first.exploratory
    assert np.all(np.abs(first.action) <= 1.0) and len(first.action) == 6
    h.ask([0.1] * 11, False)                       # wrong size
    h.ask([math.nan] + [0.0] * 16, False)          # NaN
    h.ask(GOOD, False, age_s=5.0)                  # too old (max_observation_age 0.5 s)
    assert h.ask(GOOD, True).policy_version == 1   # still running

    # Broken files replace the checkpoint: each is noticed and reported, the old actor stays.
    good_bytes = h.ckpt.read_bytes()
    atomic_write_bytes(h.ckpt, good_bytes[: len(good_bytes) // 2])  # a real checkpoint, cut
    wait_for_log(h, "truncated or corrupt")
    marker = tmp_path / "pwned"
    atomic_write_bytes(h.ckpt, pickle.dumps(Exploit(marker)))       # a pickle that would run code
    wait_for_log(h, "refuses to unpickle")
    assert not marker.exists()
    make_checkpoint(h.ckpt, "Pendulum-v1")                       # other sizes
    wait_for_log(h, "the running one has obs_dim=17")
    a = h.ask(GOOD, True)
    assert a.policy_version == 1 and np.allclose(a.action, first.action)

    # A good new checkpoint is picked up by the file watch, between two answers.
    make_checkpoint(h.ckpt, "HalfCheetah-v5", seed=2)
    wait_for_log(h, "policy version 2")
    second = h.ask(GOOD, True)
    assert second.policy_version == 2 and not np.allclose(second.action, first.action)
    # /diagnostics tells the same story.
    h.probe.spin_for(0.8)
    status = h.diagnostics[-1][1].status[0]
    values = {kv.key: kv.value for kv in status.values}
    assert status.name == "/policy_node: policy"
    assert values["skipped_wrong_size"] == "1" and values["skipped_too_old"] == "1"
    assert values["policy_version"] == "2" and values["reload_failures"] == "3"
    assert float(values["compute_us_p99"]) > 0 and values["inference_backend"] == "numpy"
    assert h.node.stop() == 0, h.node.log()
    stats = read_json(tmp_path / "policy.json")
    assert stats["skipped"] == {"wrong_size": 1, "non_finite": 1, "too_old": 1}, stats
    assert stats["reload_failures"] == 3 and stats["reloads"] == 1, stats
    assert stats["compute_us"]["count"] == stats["answered"]
    log = h.node.log()
    assert "has 11 values, the actor" in log and "expects 17" in log
    too_old = re.search(r"observation episode 0 step 4 is (\d+\.\d+) s old \(max_observation_age 0.5 s\): "
                        r"not answered", log)
    assert too_old and 5.0 <= float(too_old.group(1)) < 30.0, log  # its stamp's age, and a handling delay


def test_a_live_max_observation_age_decides_what_is_answered(tmp_path, ros):
    """The same 5 s old observation, asked under each max_observation_age set live: refused
    at 0.5 s (the default), answered at 10 s and at 0 (answer all), refused again at 1 s; a
    negative age is refused and the running one kept."""
    from helpers.ros_testing import Parameters

    h = PolicyHarness(ros, tmp_path)
    params = Parameters(h.probe, "/policy_node")
    h.ask(GOOD, False, age_s=5.0)
    for max_age, answered in ((10.0, True), (0.0, True), (1.0, False)):
        assert all(r.successful for r in params.set(max_observation_age=max_age)), max_age
        h.ask(GOOD, answered, age_s=5.0)
    (negative,) = params.set(max_observation_age=-1.0)
    assert not negative.successful and "max_observation_age must be >= 0" in negative.reason
    h.ask(GOOD, False, age_s=5.0)
    assert h.node.stop() == 0, h.node.log()
    assert read_json(tmp_path / "policy.json")["skipped"] == {"too_old": 3}  # (one line: the rest wait for their gap)


def test_the_reload_service_keeps_the_old_actor_on_failure_and_loads_a_good_one(tmp_path, ros):
    h = PolicyHarness(ros, tmp_path, {"watch_checkpoint": False})
    first = h.ask(GOOD, True)
    atomic_write_bytes(h.ckpt, b"\x00" * 100)
    response = h.probe.call(Trigger, "/policy_node/reload")
    assert not response.success and "keeping policy version 1" in response.message
    assert "not a valid ddpg_ros checkpoint" in response.message
    assert h.ask(GOOD, True).policy_version == 1
    make_checkpoint(h.ckpt, "HalfCheetah-v5", seed=2)
    h.probe.spin_for(0.5)
    assert h.ask(GOOD, True).policy_version == 1  # no watch: only the service reloads
    response = h.probe.call(Trigger, "/policy_node/reload")
    assert response.success and "policy version 2" in response.message, response.message
    second = h.ask(GOOD, True)
    assert second.policy_version == 2 and not np.allclose(second.action, first.action)
    assert h.node.stop() == 0, h.node.log()


@pytest.mark.parametrize("kind", ["gaussian", "ou", "param"])
def test_policy_exploration_stays_in_bounds_and_is_flagged(tmp_path, ros, kind):
    h = PolicyHarness(ros, tmp_path, {"exploration": kind, "exploration_sigma": 0.3})
    answers = [h.ask(GOOD, True) for _ in range(8)]
    assert h.node.stop() == 0, h.node.log()
    assert all(a.exploratory for a in answers)
    acts = np.array([a.action for a in answers])
    assert np.all(np.abs(acts) <= 1.0)
    # The noise is there: the answers differ from the actor's own action ...
    clean = Policy.load(h.ckpt)(np.array(GOOD, dtype=np.float32))
    assert np.all(np.abs(acts - clean).max(axis=1) > 1e-3)
    # ... and action noise changes from step to step, while parameter noise keeps one
    # perturbation for the whole episode (Plappert et al.).
    spread = np.ptp(acts, axis=0).max()
    assert spread > 1e-3 if kind != "param" else spread < 1e-6


def test_bad_configuration_exits_with_a_clear_message(tmp_path, ros):
    pickled = tmp_path / "actor.pt"
    pickled.write_bytes(b"PK\x03\x04" + b"\x00" * 64)
    cases = [
        ("sim_node", {"env_id": "NoSuchEnv-v9"}, "NoSuchEnv-v9"),
        ("sim_node", {"env_id": "CartPole-v1"}, "continuous Box"),
        ("sim_node", {"mode": "fast"}, "mode must be one of"),
        ("policy_node", {}, "'checkpoint' is required"),
        ("policy_node", {"checkpoint": str(pickled)}, "refuses to unpickle"),
        ("policy_node", {"checkpoint": str(tmp_path / "missing.safetensors")}, "cannot read checkpoint"),
    ]
    procs = [ros.node(exe, params) for exe, params, _ in cases]
    for proc, (exe, params, text) in zip(procs, cases):
        code = proc.wait(60)
        assert code == 2, f"{exe} {params}: exit {code}\n{proc.log()}"
        assert text in proc.log(), proc.log()
        assert "Traceback" not in proc.log()


def test_policy_stops_cleanly_on_sigterm(tmp_path, ros):
    # SIGTERM (what a supervisor sends after SIGINT) ends the loop like SIGINT: exit 0 and
    # the statistics written, not a kill mid-wait.
    h = PolicyHarness(ros, tmp_path)
    h.ask(GOOD, True)
    h.node.proc.send_signal(signal.SIGTERM)
    code = h.node.wait(15)
    assert code == 0, h.node.log()
    assert read_json(tmp_path / "policy.json")["answered"] >= 2  # the warm-up and the question
