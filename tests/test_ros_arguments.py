"""`--ros-args` rules rcl cannot parse are the user's mistake: one `[FATAL]` line naming the
rule, exit 2, for each node executable (ddpg_ros.ros.node_main.check_ros_arguments)."""

from __future__ import annotations

import pytest

from helpers.ros_testing import BIN, ros_env

pytestmark = pytest.mark.timeout(120)

NODES = ("sim_node", "policy_node", "recorder")


def test_unparsable_ros_arguments_are_one_fatal_line_and_exit_2(tmp_path, ros):
    malformed = tmp_path / "malformed.yaml"
    malformed.write_text("a: [b\n: :")  # a flow sequence never closed
    missing = tmp_path / "missing.yaml"
    cases = {  # what follows --ros-args: the rule the message must quote
        "missing params file": ["--params-file", str(missing)],
        "malformed params file": ["--params-file", str(malformed)],
        "parameter without :=": ["-p", "rate_hz"],
    }
    runs = {}
    for node in NODES:  # all at once: each spends its seconds importing before it parses
        for case, rule in cases.items():
            log = tmp_path / f"{node}.{case.replace(' ', '_')}.log"
            proc = ros.process([str(BIN / node), "--ros-args", *rule], log, env=ros_env(ros.domain), cwd=tmp_path)
            runs[node, case] = proc, log, " ".join(rule)
    for (node, case), (proc, log, rule) in runs.items():
        code = proc.wait(90)
        lines = log.read_text().splitlines()
        assert code == 2, f"{node}, {case}: exit {code}\n{log.read_text()}"
        assert len(lines) == 1, f"{node}, {case}: one line expected\n{log.read_text()}"
        assert lines[0].startswith(f"[FATAL] [{node}]: --ros-args: ") and f"'{rule}'" in lines[0], lines[0]
    assert not (tmp_path / "rosbag2").exists() and not list(tmp_path.glob("rosbag2_*"))  # the recorder wrote nothing
