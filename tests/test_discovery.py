"""Discovery stays on this host unless the user set a range (ddpg_ros.ros.discovery)."""

from __future__ import annotations

import os
import signal

from ddpg_ros.ros.discovery import describe, localhost_by_default
from helpers.ros_testing import BIN


def test_unset_range_becomes_localhost_and_a_users_choice_is_kept():
    env = {}
    assert localhost_by_default(env) == "LOCALHOST" and env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    for value in ("SUBNET", "OFF", "SYSTEM_DEFAULT", "LOCALHOST"):
        env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": value, "ROS_DOMAIN_ID": "42"}
        assert localhost_by_default(env) == value
        assert env == {"ROS_AUTOMATIC_DISCOVERY_RANGE": value, "ROS_DOMAIN_ID": "42"}
    assert describe({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "ROS_DOMAIN_ID": "7"}) == "discovery SUBNET, ROS_DOMAIN_ID 7"


def test_the_range_a_node_starts_with_is_the_one_it_discovers_with(tmp_path, ros):
    """Two sim_nodes on one domain: one started without the variable (LOCALHOST by default:
    found by a local peer), one with the user's OFF (kept, so it discovers nobody and nobody
    finds it, even on this host). Once the first is found, the second stays unseen."""
    domain = ros.domain
    base = {k: v for k, v in os.environ.items() if k != "ROS_AUTOMATIC_DISCOVERY_RANGE"}
    base["ROS_DOMAIN_ID"] = str(domain)
    sims = {}
    for ns, extra in (("/unset", {}), ("/off", {"ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF"})):
        sims[ns] = ros.process([str(BIN / "sim_node"), "--ros-args", "-r", f"__ns:={ns}", "-p", "env_id:=Pendulum-v1",
                                "-p", "wait_for_policy:=false"], tmp_path / f"sim_node{ns.replace('/', '_')}.log",
                               env={**base, **extra}, cwd=tmp_path)
    probe = ros.probe()
    probe.spin_until(lambda: probe.node.count_publishers("/unset/observation") > 0, 60, "the default-range sim")
    probe.spin_for(3.0)
    assert probe.node.count_publishers("/off/observation") == 0
    for proc in sims.values():
        proc.send_signal(signal.SIGINT)
        proc.wait(30)
    logs = {ns: (tmp_path / f"sim_node{ns.replace('/', '_')}.log").read_text() for ns in sims}
    assert f"discovery LOCALHOST, ROS_DOMAIN_ID {domain}" in logs["/unset"]
    assert f"discovery OFF, ROS_DOMAIN_ID {domain}" in logs["/off"]
