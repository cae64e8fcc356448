"""Live parameters set by anyone on the domain (these wheels have no DDS-Security): through the
real parameter services, every hostile value of every live parameter is refused with its reason,
one log line each, counted, the value kept, and the node goes on answering. One process per node
kind, every value sent to it in one set_parameters request."""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass

import pytest
from ddpg_ros_msgs.msg import Observation

from ddpg_ros.parameter_spec import NodeParameterSet, parameter, positive
from helpers.recording_support import read_with_mcap
from helpers.ros_testing import Parameters, make_checkpoint, read_json

pytestmark = pytest.mark.timeout(180)

# (parameter, value, what the reason says), for sim_node's live parameters.
SIM_HOSTILE = [
    *[("rate_hz", v, "rate_hz must be a finite number") for v in (math.nan, math.inf, -math.inf)],
    ("rate_hz", 1e300, "rate_hz must be <= 100000"), ("rate_hz", 2**62, "rate_hz must be <= 100000"),
    ("rate_hz", -1.0, "rate_hz must be >= 0"), ("rate_hz", "fast", "Wrong parameter type"),
    ("rate_hz", True, "Wrong parameter type"), ("rate_hz", [50.0], "Wrong parameter type"),
    *[("action_timeout", v, "action_timeout must be a finite number") for v in (math.nan, math.inf)],
    ("action_timeout", 1e300, "action_timeout must be <= 3600"), ("action_timeout", 0.0, "action_timeout must be > 0"),
    ("action_timeout", -1, "action_timeout must be > 0"),
    ("fallback", "bogus", "fallback must be one of hold, zero"), ("fallback", "", "must be one of"),
    ("fallback", "x" * 100_000, "fallback must be one of hold, zero, got 'xxx"),
    ("fallback", 1, "Wrong parameter type"),
    *[("obs_noise", v, "obs_noise must be a finite number") for v in (math.nan, math.inf)],
    ("obs_noise", 1e300, "obs_noise must be <= 1000"), ("obs_noise", -0.1, "obs_noise must be >= 0"),
    *[("inject_delay_ms", v, "inject_delay_ms must be a finite number") for v in (math.nan, math.inf)],
    ("inject_delay_ms", 1e300, "inject_delay_ms must be <= 10000"), ("inject_delay_ms", -5.0, "must be >= 0"),
    *[("drop_rate", v, "drop_rate must be a finite number") for v in (math.nan, math.inf)],
    ("drop_rate", 1.5, "drop_rate must be in [0, 1]"), ("drop_rate", -0.1, "drop_rate must be in [0, 1]"),
    *[("diagnostics_period", v, "diagnostics_period must be a finite number") for v in (math.nan, math.inf)],
    ("diagnostics_period", 1e300, "diagnostics_period must be <= 3600"), ("diagnostics_period", 0, "must be > 0"),
    *[(f"{key}_scale", v, f"{key}_scale must be a finite number") for key in ("mass", "friction", "gain")
      for v in (math.nan, math.inf)],
    ("mass_scale", 0.0, "mass_scale must be > 0"), ("friction_scale", -1.0, "friction_scale must be > 0"),
    ("gain_scale", 1e300, "gain_scale must be <= 100"),
    # a finite, positive factor, which Pendulum-v1's env refuses: it has no MuJoCo model
    ("mass_scale", 2.0, "mass_scale: Pendulum-v1 is not a MuJoCo env: it has no model to scale"),
    ("rate_hz", None, "Static parameter cannot be undeclared"),  # `ros2 param delete`
    ("env_id", "~nosuchuser_ddpg/x.yaml", "read-only"), ("stats_window", 2**62, "read-only"),
]


def set_each(params: Parameters, hostile: list[tuple]) -> list:
    """One set_parameters request with each (name, value): one result each, as `ros2 param set` gets."""
    from rclpy.parameter import Parameter

    future = params.client.set_parameters([Parameter(name, value=value) for name, value, _ in hostile])
    params.probe.spin_until(future.done, 30, "the set_parameters answer")
    return future.result().results


def assert_refused_with_reasons(results: list, hostile: list[tuple]) -> None:
    wrong = [f"{name}={str(value)[:20]}: {r.successful} {r.reason!r}"
             for (name, value, reason), r in zip(hostile, results)
             if r.successful or reason not in r.reason or "\n" in r.reason]
    assert len(results) == len(hostile) and not wrong, "\n".join(wrong)


def test_sim_node_refuses_every_hostile_live_value_and_keeps_stepping(tmp_path, ros):
    stats = tmp_path / "sim.json"
    sim = ros.node("sim_node", {"env_id": "Pendulum-v1", "rate_hz": 20.0, "wait_for_policy": False,
                                "stats_file": str(stats)})
    params = Parameters(ros.probe(), "/sim_node")
    assert_refused_with_reasons(set_each(params, SIM_HOSTILE), SIM_HOSTILE)
    names = ["rate_hz", "action_timeout", "fallback", "obs_noise", "inject_delay_ms", "drop_rate", "diagnostics_period",
             "mass_scale", "friction_scale", "gain_scale"]
    assert params.get(*names) == [20.0, 0.1, "hold", 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0]
    (good,) = params.set(inject_delay_ms=10_000.0)  # the bound itself is taken
    assert good.successful, good.reason
    assert sim.proc.poll() is None, sim.log()
    assert sim.stop() == 0, sim.log()
    refused = assert_logged(sim.log(), SIM_HOSTILE)
    assert read_json(stats)["parameter_changes_refused"] == refused and read_json(stats)["steps"] > 0


RCLPY_REFUSALS = ("Wrong parameter type", "read-only", "Static parameter cannot be undeclared")  # before our checks


def assert_logged(log: str, hostile: list[tuple]) -> int:
    """One log line for each value the node's own checks refused (rclpy refuses a wrong type or a
    read-only parameter before they run, and logs nothing), and no traceback; how many."""
    ours = sum(1 for *_, reason in hostile if reason not in RCLPY_REFUSALS)
    assert log.count("parameter change refused: ") == ours and "Traceback" not in log, log
    return ours


def _crafted_checkpoints(tmp_path) -> dict[str, str]:
    """Actor files that must not load: a network of 1e10 weights, NaN weights, one too large to read."""
    good = make_checkpoint(tmp_path / "good.safetensors", "Pendulum-v1").read_bytes()
    length = int.from_bytes(good[:8], "little")
    header = json.loads(good[8:8 + length])
    meta = json.loads(header["__metadata__"]["ddpg_ros"])
    meta["config"]["network"]["hidden"] = [100000, 100000]
    header["__metadata__"]["ddpg_ros"] = json.dumps(meta)
    text = json.dumps(header).encode()
    (tmp_path / "huge.safetensors").write_bytes(len(text).to_bytes(8, "little") + text + good[8 + length:])
    nan = good[:-4] + b"\x00\x00\xc0\x7f"  # the last weight (a float32 of the final bias) NaN
    (tmp_path / "nan.safetensors").write_bytes(nan)
    with open(tmp_path / "large.safetensors", "wb") as f:
        f.truncate(16 * 1024 * 1024 + 1)
    os.mkfifo(tmp_path / "fifo")
    return {name: str(tmp_path / f"{name}.safetensors") for name in ("huge", "nan", "large")}


def _policy_hostile(tmp_path) -> list[tuple]:
    files = _crafted_checkpoints(tmp_path)
    not_loaded = "checkpoint not loaded, keeping"
    return [
        ("checkpoint", "/dev/zero", "not a regular file (a character device)"),
        ("checkpoint", str(tmp_path), "not a regular file (a directory)"),
        ("checkpoint", str(tmp_path / "fifo"), "not a regular file (a FIFO)"),
        ("checkpoint", "~nosuchuser_ddpg/actor.safetensors", "checkpoint names a user with no home folder"),
        ("checkpoint", files["large"], "16777217 bytes, more than the 16777216 allowed"),
        ("checkpoint", files["huge"], f"{not_loaded} "), ("checkpoint", files["huge"], "each 1 to 16384 wide"),
        ("checkpoint", files["nan"], "holds NaN or infinite values"), ("checkpoint", "", "must name an actor file"),
        ("checkpoint", 5, "Wrong parameter type"),
        ("checkpoint", "/tmp/a\0b", "cannot read checkpoint '/tmp/a'"),  # rcl's strings end at a NUL
        ("exploration", "brownian", "exploration must be one of"), ("exploration", "", "exploration must be one of"),
        *[("exploration_sigma", v, "exploration_sigma must be a finite number") for v in (math.nan, math.inf)],
        ("exploration_sigma", 1e300, "exploration_sigma must be <= 10"), ("exploration_sigma", -1.0, "must be >= 0"),
        *[("ou_theta", v, "ou_theta must be a finite number") for v in (math.nan, -math.inf)],
        ("ou_theta", 3.0, "ou_theta must be <= 2"), ("ou_theta", -0.5, "ou_theta must be >= 0"),
        *[("max_observation_age", v, "max_observation_age must be a finite number") for v in (math.nan, math.inf)],
        ("max_observation_age", -1.0, "max_observation_age must be >= 0"),
        *[("stale_after", v, "stale_after must be a finite number") for v in (math.nan, math.inf)],
        ("stale_after", 0.0, "stale_after must be > 0"), ("safe_command", "boom", "safe_command must be one of"),
        ("seed", -1, "read-only"), ("interface", "~nosuchuser_ddpg/x.yaml", "read-only"),
    ]


def test_policy_node_refuses_every_hostile_live_value_and_keeps_answering(tmp_path, ros):
    from ddpg_ros_msgs.msg import Action, Observation

    checkpoint = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1")
    stats = tmp_path / "policy.json"
    policy = ros.node("policy_node", {"checkpoint": str(checkpoint), "max_observation_age": 0.0,
                                      "stats_file": str(stats)})
    probe = ros.probe()
    answers: list = []
    probe.subscribe(Action, "action", answers.append)
    pub = probe.publisher(Observation, "observation")
    params = Parameters(probe, "/policy_node")
    hostile = _policy_hostile(tmp_path)
    assert_refused_with_reasons(set_each(params, hostile), hostile)
    assert params.get("checkpoint", "exploration", "exploration_sigma", "ou_theta") == [str(checkpoint), "none",
                                                                                         0.1, 0.15]
    probe.spin_until(lambda: pub.get_subscription_count() > 0, 30, "policy_node's subscription")
    pub.publish(Observation(episode=0, step=0, observation=[1.0, 0.0, 0.5]))
    probe.spin_until(lambda: answers, 10, "an answer after the hostile values")
    assert answers[-1].policy_version == 1 and all(math.isfinite(a) for a in answers[-1].action)
    assert policy.stop() == 0, policy.log()
    assert read_json(stats)["parameter_changes_refused"] == assert_logged(policy.log(), hostile)


def test_the_recorder_takes_no_live_value_and_keeps_recording(tmp_path, ros):
    recorder = ros.node("recorder", {"output": str(tmp_path / "bag"), "stats_file": str(tmp_path / "rec.json")})
    probe = ros.probe()
    params = Parameters(probe, "/recorder")
    hostile = [("flush_period", math.inf, "read-only"), ("qos_depth", 2**40, "read-only"),
               ("output", "~nosuchuser_ddpg/bag", "read-only"), ("compression", "x" * 100_000, "read-only")]
    assert_refused_with_reasons(set_each(params, hostile), hostile)
    assert params.get("flush_period", "qos_depth") == [0.5, 10000]
    # And it records what comes after (a bag with no message is removed as the recorder closes).
    observations = probe.publisher(Observation, "observation")
    probe.spin_until(lambda: observations.get_subscription_count() > 0, 60, "the recorder's subscription")
    for step in range(5):
        observations.publish(Observation(observation=[0.0, 1.0, 0.0], step=step))
    probe.spin_for(1.0)  # in flight; the recorder takes what it received as it stops
    assert recorder.stop() == 0, recorder.log()
    assert "Traceback" not in recorder.log()
    assert len(read_with_mcap(tmp_path / "bag")["/observation"]) == 5


def test_hostile_start_up_values_are_one_line_and_exit_2(tmp_path, ros):
    os.mkfifo(tmp_path / "fifo.yaml")  # a reader of it would block forever
    cases = [
        ("sim_node", {"env_id": str(tmp_path / "fifo.yaml")}, "env_id must name a regular file"),
        ("policy_node", {"interface": str(tmp_path / "fifo.yaml"), "checkpoint": "x"}, "interface must name a regular"),
        ("sim_node", {"stats_window": 2**62}, "stats_window must be <= 1e+07, got 4.61169e+18"),
        ("sim_node", {"env_id": "~nosuchuser_ddpg/task.yaml"}, "env_id names a user with no home folder"),
        ("recorder", {"flush_period": "inf", "output": "bag"}, "flush_period must be a finite number, got inf"),
        ("recorder", {"output": "~nosuchuser_ddpg/bag"}, "output names a user with no home folder"),
        ("recorder", {"qos_depth": 2**32, "output": "bag2"}, "qos_depth must be <= 1e+06"),
        ("policy_node", {"checkpoint": "~nosuchuser_ddpg/actor.safetensors"}, "checkpoint names a user with no home"),
    ]
    nodes = [ros.node(exe, params) for exe, params, _ in cases]
    for node, (exe, params, message) in zip(nodes, cases):
        code, log = node.wait(60), node.log()
        assert code == 2 and message in log and "Traceback" not in log, f"{exe} {params}: exit {code}\n{log}"


@dataclass(frozen=True)
class _Fragile(NodeParameterSet):
    """Parameters whose apply and check raise: what the safety net of NodeParameters turns into refusals."""

    period: float = parameter(1.0, "seconds", live=True, check=positive)
    label: str = parameter("a", "text", live=True,
                           check=lambda v: None if v == "a" else v.decode())  # str has no decode: AttributeError


def test_whatever_an_apply_or_a_check_raises_is_a_refusal_and_the_node_goes_on(ros):
    from rclpy.parameter import Parameter

    from ddpg_ros.ros.parameters import NodeParameters

    node = ros.probe(name="fragile").node
    declared = NodeParameters(node, _Fragile, apply=lambda new: 1 / 0 if new.period == 2.0 else None)
    raised, unchecked, taken = (node.set_parameters([Parameter(name, value=value)])[0] for name, value in
                                (("period", 2.0), ("label", "b"), ("period", 3.0)))
    assert not raised.successful and raised.reason == "period not applied: ZeroDivisionError: division by zero"
    assert not unchecked.successful and "label cannot be checked: AttributeError" in unchecked.reason
    assert taken.successful and declared.current.period == 3.0 and declared.current.label == "a"
    assert declared.refused == 2
