"""Discovery stays on this host unless the user set a range (ddpg_ros.ros.discovery)."""

from __future__ import annotations

import os
import subprocess

from ddpg_ros.ros.discovery import describe, localhost_by_default
from ros_testing import new_domain
from ros_testing import BIN


def test_unset_range_becomes_localhost_and_a_users_choice_is_kept():
    env = {}
    assert localhost_by_default(env) == "LOCALHOST" and env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    for value in ("SUBNET", "OFF", "SYSTEM_DEFAULT", "LOCALHOST"):
        env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": value, "ROS_DOMAIN_ID": "42"}
        assert localhost_by_default(env) == value
        assert env == {"ROS_AUTOMATIC_DISCOVERY_RANGE": value, "ROS_DOMAIN_ID": "42"}
    assert describe({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_DOMAIN_ID": "7"}) == "discovery SUBNET, ROS_DOMAIN_ID 7"


def test_a_node_started_without_the_variable_discovers_on_localhost_only(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "ROS_AUTOMATIC_DISCOVERY_RANGE"}
    env["ROS_DOMAIN_ID"] = str(new_domain())
    out = subprocess.run([str(BIN / "sim_node"), "--ros-args", "-p", "env_id:=Pendulum-v1", "-p", "mode:=lockstep",
                          "-p", "max_steps:=2", "-p", "wait_for_policy:=false", "-p", "action_timeout:=0.05"],
                         env=env, capture_output=True, text=True, timeout=90, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert f"discovery LOCALHOST, ROS_DOMAIN_ID {env['ROS_DOMAIN_ID']}" in out.stdout + out.stderr
