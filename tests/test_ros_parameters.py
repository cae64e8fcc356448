"""Parameters as ROS 2 users set them: live through the parameter services (what `ros2 param`
calls), refused with a reason, read-only where a change cannot apply, integers for doubles
through -p and params files, `--help`, and lean_wait:=false (the executor's wait)."""

from __future__ import annotations

import subprocess

import pytest
from diagnostic_msgs.msg import DiagnosticArray

from helpers.ros_testing import BIN, Parameters, Probe, make_checkpoint, new_domain, read_json, ros_env

pytestmark = pytest.mark.timeout(180)


def diagnostics_values(probe: Probe, hardware_part: str, timeout: float = 10.0) -> dict:
    got: list = []
    sub = probe.subscribe(DiagnosticArray, "/diagnostics", got.append)
    probe.spin_until(lambda: any(hardware_part in s.name for m in got for s in m.status), timeout, "diagnostics")
    probe.node.destroy_subscription(sub)
    status = next(s for m in reversed(got) for s in m.status if hardware_part in s.name)
    return {kv.key: kv.value for kv in status.values}


def test_sim_node_applies_live_parameters_and_refuses_bad_ones(tmp_path, ros):
    sim = ros.node("sim_node", {"env_id": "Pendulum-v1", "rate_hz": 20.0,
                                "wait_for_policy": False, "diagnostics_period": 0.5})
    probe = ros.probe()
    params = Parameters(probe, "/sim_node")
    # An integer, as `ros2 param set /sim_node rate_hz 50` sends it: applied as 50.0, to the loop's
    # schedule (its /diagnostics rate; test_sim_loop times the next tick by hand).
    (result,) = params.set(rate_hz=50)
    assert result.successful, result.reason
    assert params.get("rate_hz") == [50.0]
    assert float(diagnostics_values(probe, "sim_node: loop")["rate_hz"]) == 50.0

    refused = params.set(fallback="bogus", rate_hz=-5.0, action_timeout=0.0)
    assert [r.successful for r in refused] == [False, False, False]
    assert "fallback must be one of hold, zero" in refused[0].reason
    assert "rate_hz must be >= 0" in refused[1].reason
    assert "action_timeout must be > 0" in refused[2].reason
    (read_only,) = params.set(env_id="HalfCheetah-v5")
    assert not read_only.successful and "read-only" in read_only.reason
    # What `ros2 param dump` shows is what runs.
    assert params.get("fallback", "rate_hz", "env_id") == ["hold", 50.0, "Pendulum-v1"]
    (zero,) = params.set(fallback="zero")
    assert zero.successful and params.get("fallback") == ["zero"]
    # The perturbations are live too (trainer robustness --live, a robustness test by hand).
    assert all(r.successful for r in params.set(inject_delay_ms=100, obs_noise=0.2, drop_rate=0.1))
    assert params.get("inject_delay_ms", "obs_noise", "drop_rate") == [100.0, 0.2, 0.1]
    (drop,) = params.set(drop_rate=1.5)
    assert not drop.successful and "drop_rate must be in [0, 1]" in drop.reason
    assert sim.stop() == 0, sim.log()
    log = sim.log()
    assert "parameter rate_hz: 20.0 -> 50.0" in log and "parameter change refused: fallback" in log


def test_policy_node_loads_a_new_checkpoint_live_and_keeps_the_old_one_on_failure(tmp_path, ros):
    from ddpg_ros_msgs.msg import Action, Observation

    first = make_checkpoint(tmp_path / "first.safetensors", "Pendulum-v1", seed=0)
    second = make_checkpoint(tmp_path / "second.safetensors", "Pendulum-v1", seed=1)
    other_env = make_checkpoint(tmp_path / "cheetah.safetensors", "HalfCheetah-v5")
    policy = ros.node("policy_node", {"checkpoint": str(first), "max_observation_age": 0.0})
    probe = ros.probe()
    answers: list = []
    probe.subscribe(Action, "action", answers.append)
    pub = probe.publisher(Observation, "observation")

    def answer() -> Action:
        answers.clear()
        msg = Observation(episode=0, step=len(answers), observation=[1.0, 0.0, 0.5])
        msg.header.frame_id = "Pendulum-v1"
        probe.spin_until(lambda: pub.get_subscription_count() > 0, 30, "policy_node's subscription")
        pub.publish(msg)
        probe.spin_until(lambda: answers, 10, "an answer")
        return answers[-1]

    params = Parameters(probe, "/policy_node")
    before = answer()
    assert before.policy_version == 1 and not before.exploratory
    (missing,) = params.set(checkpoint=str(tmp_path / "missing.safetensors"))
    assert not missing.successful and "cannot read checkpoint" in missing.reason
    (mismatched,) = params.set(checkpoint=str(other_env))
    assert not mismatched.successful and "obs_dim=17" in mismatched.reason
    assert params.get("checkpoint") == [str(first)]
    assert answer().action == before.action  # the running actor was kept
    (loaded,) = params.set(checkpoint=str(second))
    assert loaded.successful, loaded.reason
    after = answer()
    assert after.policy_version == 2 and after.action != before.action
    sigma, explore = params.set(exploration_sigma=1, exploration="gaussian")  # an integer sigma, too
    assert sigma.successful and explore.successful and params.get("exploration_sigma") == [1.0]
    assert answer().exploratory
    (bad,) = params.set(exploration="brownian")
    assert not bad.successful and "exploration must be one of" in bad.reason
    assert policy.stop() == 0, policy.log()


def test_lean_wait_false_serves_everything_from_the_executor_and_answers_every_step(tmp_path, ros):
    """lean_wait:=false on both nodes: each waits in the executor's spin_once instead of a lean
    wait set, and what the lean loop runs in its slack (parameter services, the checkpoint watch,
    policy_node's /diagnostics) runs on the executor's services and timers. A lockstep loop with a
    5 s action_timeout (no load reaches it), run until stopped: all of it served while it runs,
    and no step left to the fallback."""
    from ddpg_ros_msgs.msg import Action

    checkpoint = make_checkpoint(tmp_path / "actor.safetensors", "Pendulum-v1", seed=0)
    probe = ros.probe()
    versions: set[int] = set()
    probe.subscribe(Action, "action", lambda msg: versions.add(msg.policy_version))
    policy = ros.node("policy_node", {"checkpoint": str(checkpoint), "lean_wait": False, "watch_period": 0.1,
                                      "diagnostics_period": 0.2, "stats_file": str(tmp_path / "policy.json")})
    probe.spin_until(lambda: probe.matched_publishers("action") > 0, 30, "policy_node's action publisher")
    sim = ros.node("sim_node", {"env_id": "Pendulum-v1", "mode": "lockstep", "action_timeout": 5.0, "lean_wait": False,
                                "diagnostics_period": 0.2, "stats_file": str(tmp_path / "sim.json")})
    probe.spin_until(lambda: versions == {1}, 60, "the loop's first answers")
    assert "step" in diagnostics_values(probe, "sim_node: loop")
    assert int(diagnostics_values(probe, "policy_node: policy")["answered"]) > 0  # on its timer
    (fallback,) = Parameters(probe, "/sim_node").set(fallback="zero")
    assert fallback.successful, fallback.reason
    # A new actor written over the watched file (atomically, as the trainer saves): the watch's timer reloads it.
    make_checkpoint(tmp_path / "next.safetensors", "Pendulum-v1", seed=1).replace(checkpoint)
    probe.spin_until(lambda: 2 in versions, 30, "an answer of the reloaded actor")
    assert sim.stop() == 0 and policy.stop() == 0, sim.log() + policy.log()
    stats = read_json(tmp_path / "sim.json")
    assert stats["steps"] > 0 and stats["deadline_misses"] == 0, stats  # every step had its answer
    assert read_json(tmp_path / "policy.json")["answered"] >= stats["steps"]
    assert "parameter fallback: 'hold' -> 'zero'" in sim.log(), sim.log()


@pytest.mark.parametrize("how", ["-p", "params file"])
def test_integers_are_taken_for_double_parameters(tmp_path, how):
    domain = new_domain()
    # As a user types them: 50 and 1 are integers to the command line's and YAML's typing.
    params = {"env_id": "Pendulum-v1", "rate_hz": "50", "max_steps": "20", "wait_for_policy": "false",
              "diagnostics_period": "1"}
    if how == "-p":
        cmd = [str(BIN / "sim_node"), "--ros-args", *[a for k, v in params.items() for a in ("-p", f"{k}:={v}")]]
    else:
        (tmp_path / "sim.yaml").write_text("/**:\n  ros__parameters:\n" + "".join(
            f"    {k}: {v}\n" for k, v in params.items()))
        cmd = [str(BIN / "sim_node"), "--ros-args", "--params-file", str(tmp_path / "sim.yaml")]
    done = subprocess.run(cmd, env=ros_env(domain), capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "rate=50.0 Hz" in done.stdout + done.stderr


@pytest.mark.parametrize("exe, args, message", [
    ("sim_node", ["-p", "seed:=1.5"], "seed must be an integer, got 1.5"),
    ("sim_node", ["-p", "rate_hz:=fast"], "rate_hz must be a double, got 'fast'"),
    ("sim_node", ["-p", "rate_hz:=-5.0"], "rate_hz must be >= 0, got -5"),
    ("sim_node", ["-p", "drop_rate:=1.5"], "drop_rate must be in [0, 1], got 1.5"),
    ("sim_node", ["-p", "obs_noise:=-0.1"], "obs_noise must be >= 0, got -0.1"),
    ("sim_node", ["-p", "obs_noise_scale:=[1.0, 2.0]"], "obs_noise_scale must have 1 or 3 values"),
    ("sim_node", ["-p", "env_id:=MountainCarContinuous-v0", "-p", "inject_delay_ms:=20.0"],
     "MountainCarContinuous-v0 has no env.dt, so inject_delay_ms has no step to delay within"),
    ("policy_node", ["-p", "exploration_sigma:=[1]"], "exploration_sigma must be a double"),
])
def test_a_value_of_the_wrong_type_is_one_line_and_exit_2(tmp_path, exe, args, message):
    done = subprocess.run([str(BIN / exe), "--ros-args", *args], env=ros_env(new_domain()), capture_output=True,
                          text=True, timeout=60)
    out = done.stdout + done.stderr
    assert done.returncode == 2, out
    assert message in out and "Traceback" not in out


@pytest.mark.parametrize("exe", ["sim_node", "policy_node", "recorder"])
def test_help_prints_the_parameters_and_starts_nothing(exe):
    done = subprocess.run([str(BIN / exe), "--help"], capture_output=True, text=True, timeout=30)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith(f"usage: {exe}")
    assert ("  [live]\n" in done.stdout) == (exe != "recorder")  # the recorder's are all read-only
    assert "Traceback" not in done.stderr and "[INFO]" not in done.stdout + done.stderr
