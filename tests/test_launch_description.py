"""ddpg_ros.ros.launch_description: the launcher's description files and command-line overrides."""

from __future__ import annotations

import pytest

from ddpg_ros.ros.launch_description import LaunchError, apply_overrides, parse_description


def test_overrides_set_typed_parameters_and_a_namespace_and_bad_descriptions_are_refused():
    specs = parse_description({"nodes": [{"executable": "sim_node", "parameters": {"env_id": "Pendulum-v1"}},
                                         {"executable": "policy_node"}]})
    apply_overrides(specs, ["sim_node.rate_hz=100.0", "sim_node.publish_clock=true", "policy_node.seed=3"], "/r1")
    assert specs[0].parameters == {"env_id": "Pendulum-v1", "rate_hz": 100.0, "publish_clock": True}
    assert specs[1].parameters == {"seed": 3}
    assert {s.namespace for s in specs} == {"/r1"}
    with pytest.raises(LaunchError, match="non-empty list"):
        parse_description({"nodes": []})
    with pytest.raises(LaunchError, match="unknown keys"):
        parse_description({"nodes": [{"executable": "x", "params": {}}]})
    with pytest.raises(LaunchError, match="share a name"):
        parse_description({"nodes": [{"executable": "x"}, {"executable": "x"}]})
