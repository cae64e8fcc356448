"""The `latency` tool as a user runs it (through the ament layout, as `ros2 run` finds it):
a short run, its JSON, table and histogram, and the budget's exit codes. Statistics only
are checked here, never latency figures: those belong to the tool's own runs and CI gate."""

from __future__ import annotations

import json
import shutil
import subprocess

import pytest

from helpers.ros_testing import new_domain
from helpers.ros_testing import ROOT, ros_env
from test_ros_install import ros2run_find

pytestmark = pytest.mark.timeout(240)

KEYS = {"p50_ms", "p90_ms", "p99_ms", "p999_ms", "max_ms", "misses"}


def run_latency(tmp_path, *args, domain=None):
    domain = domain if domain is not None else new_domain()
    tmp_path.mkdir(parents=True, exist_ok=True)
    exe = ros2run_find("ddpg_ros", "latency")
    return subprocess.run([exe, "--out", str(tmp_path), "--env", "Pendulum-v1", *args],
                          env={**ros_env(domain), "AMENT_PREFIX_PATH": ""}, capture_output=True, text=True,
                          timeout=200, cwd=tmp_path)


def test_short_run_writes_json_table_and_histogram(tmp_path, monkeypatch):
    monkeypatch.setenv("AMENT_PREFIX_PATH", __import__("sys").prefix)
    out = run_latency(tmp_path, "--rate", "100", "--steps", "300", "--record", "--json", str(tmp_path / "r.json"),
                      "--max-p99-ms", "1000", "--max-misses", "300")
    assert out.returncode == 0, out.stdout + out.stderr
    result = json.loads((tmp_path / "r.json").read_text())
    for part in ("loop", "floor"):
        assert KEYS <= set(result[part]), result[part]
        d = result[part]
        assert 0 < d["p50_ms"] <= d["p90_ms"] <= d["p99_ms"] <= d["p999_ms"] <= d["max_ms"]
    # Every step answered or counted a miss (the reset after Pendulum's 200-step limit is neither).
    assert result["loop"]["count"] + result["loop"]["misses"] >= 295, result["loop"]
    assert result["floor"]["count"] + result["floor"]["misses"] == 300
    assert set(result["ratio"]) == KEYS - {"misses"}
    assert result["load_average_start"] and result["config"]["record"] is True
    # The recorder lost nothing: one observation per step plus each reset, every answer.
    messages = result["recorder"]["messages"]
    assert messages["/observation"] == 300 + result["episodes"]
    assert messages["/action"] == result["policy_answered"]
    assert (tmp_path / "latency.png").stat().st_size > 10_000
    assert "loop / floor" in out.stdout and "within budget" in out.stdout
    # The tick profile: the sim timed every step's physics and every observation it sent, and the
    # transport is the round trip less policy_node's compute.
    assert result["sim_physics_us"]["count"] == 300 and result["sim_publish_us"]["count"] == 300 + result["episodes"]
    profile = result["profile_us"]
    assert profile["round trip"]["p50"] == pytest.approx(result["loop"]["p50_ms"] * 1e3)
    assert profile["transport (round trip - compute)"]["p50"] == pytest.approx(
        profile["round trip"]["p50"] - result["policy_compute_us"]["p50"])
    assert all(0 < profile[part]["p50"] <= profile[part]["p99"] for part in
               ("sim physics", "sim compose + publish", "policy compute", "  of which the actor")), profile
    assert "tick profile (us)" in out.stdout


def test_budget_exceeded_exits_1_and_bad_options_exit_2(tmp_path, monkeypatch):
    monkeypatch.setenv("AMENT_PREFIX_PATH", __import__("sys").prefix)
    out = run_latency(tmp_path, "--steps", "100", "--no-floor", "--max-p99-ms", "0.000001")
    assert out.returncode == 1, out.stdout + out.stderr
    assert "budget exceeded: loop p99" in out.stderr
    assert json.loads((tmp_path / "latency.json").read_text())["budget"]["failures"]
    for args, text in ((["--rate", "0"], "--rate must be > 0"),
                       (["--env", "NoSuchEnv-v0"], "NoSuchEnv-v0"),
                       (["--set", "nobody.x=1"], "no node named")):
        bad = run_latency(tmp_path / "bad", *args)
        assert bad.returncode == 2 and text in bad.stderr, bad.stderr


def test_the_ros2_control_loop_is_measured_with_the_same_json(tmp_path, monkeypatch):
    monkeypatch.setenv("AMENT_PREFIX_PATH", __import__("sys").prefix)
    out = run_latency(tmp_path, "--env", "InvertedPendulum-v5", "--interface", "ros2_control", "--rate", "100",
                      "--steps", "300", "--floor-steps", "100", "--max-p99-ms", "1000", "--max-misses", "300")
    assert out.returncode == 0, out.stdout + out.stderr
    result = json.loads((tmp_path / "latency.json").read_text())
    assert result["config"]["interface"] == "ros2_control"
    for part in ("loop", "floor"):
        assert KEYS <= set(result[part]) and result[part]["p50_ms"] > 0, result[part]
    # Each step but the resets (InvertedPendulum's untrained pole falls often) timed joint_states -> command.
    assert result["loop"]["count"] + result["loop"]["misses"] >= 300 - result["episodes"], result
    assert result["policy_answered"] >= result["loop"]["count"]
    assert result["policy_compute_us"]["count"] == result["policy_answered"]
    assert "forward_command_controller/commands" in (tmp_path / "interface.yaml").read_text()
    bad = run_latency(tmp_path / "bad", "--interface", "ros2_control")  # Pendulum-v1: no joints
    assert bad.returncode == 2 and "not a MuJoCo env" in bad.stderr, bad.stderr


def test_a_task_file_is_measured_through_its_ros2_control_topics(tmp_path, monkeypatch):
    """--env names a task file relative to where latency runs; the loop speaks the task's
    joint_states and sensors/<name>, which policy_node reads through the task's interface file."""
    monkeypatch.setenv("AMENT_PREFIX_PATH", __import__("sys").prefix)
    shutil.copytree(ROOT / "examples" / "cart_pole", tmp_path / "cart_pole")
    out = run_latency(tmp_path, "--env", "cart_pole/task.yaml", "--interface", "ros2_control", "--rate", "100",
                      "--steps", "200", "--no-floor", "--max-misses", "200")
    assert out.returncode == 0, out.stdout + out.stderr
    result = json.loads((tmp_path / "latency.json").read_text())
    assert result["config"]["env"] == "cart_pole/task.yaml" and result["loop"]["p50_ms"] > 0
    # Each step but the resets (the untrained actor lets the pole fall within a second) timed.
    assert result["loop"]["count"] + result["loop"]["misses"] >= 200 - result["episodes"], result
    assert result["policy_answered"] >= result["loop"]["count"]
    assert "sensors/pole_gyro" in (tmp_path / "interface.yaml").read_text()


def test_each_budget_option_fails_the_gate_on_its_own_figure_alone():
    """.ci/run's gate options on a made-up result: each fails on its figure past its limit, at
    the limit it passes, and a figure that is not a number fails."""
    from argparse import Namespace

    from latency.report import check_budget

    result = {"loop": {"p99_ms": 3.0, "misses": 5}, "floor": {"p99_ms": 1.0}, "achieved_rate_hz": 96.0}

    def failures(result=result, **options) -> list[str]:
        unset = dict.fromkeys(("max_p99_ratio", "max_p99_ms", "max_misses", "min_rate"))
        return check_budget(result, Namespace(**{**unset, "rate": 100.0, **options}))

    assert failures() == []
    assert failures(max_p99_ratio=3, max_p99_ms=3, max_misses=5, min_rate=0.96) == []
    assert failures(max_p99_ratio=2.9) == ["loop p99 3.000 ms > 2.9 x floor p99 1.000 ms = 2.900 ms"]
    assert failures(max_p99_ms=2.5) == ["loop p99 3.000 ms > ceiling 2.5 ms"]
    assert failures(max_misses=4) == ["loop misses 5 > 4"]
    assert failures(min_rate=0.97) == ["achieved 96.00 Hz < 0.97 x 100 Hz"]
    not_run = {"loop": {"p99_ms": float("nan"), "misses": 0}, "floor": {"p99_ms": 1.0}, "achieved_rate_hz": None}
    assert len(failures(not_run, max_p99_ratio=3, max_p99_ms=8, min_rate=0.95)) == 3


def test_a_refused_rt_priority_is_reported_and_the_run_goes_on(tmp_path, monkeypatch):
    """--rt-priority where SCHED_FIFO is not permitted (here: without CAP_SYS_NICE, RLIMIT_RTPRIO
    0): the loop runs at the default scheduling and the JSON says why."""
    import resource
    import sys

    if resource.getrlimit(resource.RLIMIT_RTPRIO)[0] > 0 or shutil.which("setpriv") is None:
        pytest.skip("cannot take SCHED_FIFO away here (RLIMIT_RTPRIO > 0, or no setpriv)")
    monkeypatch.setenv("AMENT_PREFIX_PATH", sys.prefix)
    exe = ros2run_find("ddpg_ros", "latency")
    out = subprocess.run(["setpriv", "--bounding-set", "-sys_nice", "--inh-caps", "-sys_nice", exe, "--out",
                          str(tmp_path), "--env", "Pendulum-v1", "--steps", "50", "--no-floor", "--rt-priority", "20"],
                         env={**ros_env(new_domain()), "AMENT_PREFIX_PATH": ""}, capture_output=True, text=True,
                         timeout=200, cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    config = json.loads((tmp_path / "latency.json").read_text())["config"]
    assert config["rt_priority"] == "20" and "SCHED_FIFO 20 not permitted" in config["scheduling"], config
